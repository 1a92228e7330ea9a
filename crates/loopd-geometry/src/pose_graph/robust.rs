//! Robust kernels on loop edges, annealing and the χ² rejection gate.
//!
//! Kernels act on the squared Mahalanobis norm `s = rᵀΩr`:
//! - Cauchy, scale c: `ρ(s) = c²·ln(1 + s/c²)`, weight `ρ'(s) = 1/(1 + s/c²)`;
//! - Huber, scale c: `ρ(s) = s` for `s ≤ c²`, else `2c√s − c²`; weight `min(1, c/√s)`.
//!
//! Solving is iteratively re-weighted least squares: weights from the current χ², then an LM
//! solve with those weights. The kernel scale starts at `max(c, √(max initial loop χ²))` (every
//! loop weight ≥ ½, a nearly convex problem) and halves each round down to `c`, then re-weights at
//! `c` until the weights settle. After that, loops with `χ² > gate` are rejected (weight 0) and the
//! re-weighting at `c` runs once more without them. A loop whose final weight is below ½ is
//! reported as down-weighted.

use super::{Edge, EdgeKind, LoopReport, PoseGraphParams, PoseGraphResult, solver};
use crate::error::GeometryError;
use crate::sim3::Sim3;

/// Robust kernel on loop-edge χ².
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RobustKernel {
    /// Cauchy (Lorentzian) kernel with scale `c` in units of the Mahalanobis norm.
    Cauchy {
        /// Scale c.
        scale: f64,
    },
    /// Huber kernel with threshold `c` on the Mahalanobis norm.
    Huber {
        /// Scale c.
        scale: f64,
    },
}

/// Final status of a loop edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoopStatus {
    /// Weight ≥ ½.
    Accepted,
    /// Kept, but with weight < ½.
    DownWeighted,
    /// Removed by the χ² gate.
    Rejected,
}

impl RobustKernel {
    fn scale(&self) -> f64 {
        match *self {
            Self::Cauchy { scale } | Self::Huber { scale } => scale,
        }
    }

    fn with_scale(&self, c: f64) -> Self {
        match *self {
            Self::Cauchy { .. } => Self::Cauchy { scale: c },
            Self::Huber { .. } => Self::Huber { scale: c },
        }
    }

    /// IRLS weight `ρ'(s)`.
    pub fn weight(&self, chi2: f64) -> f64 {
        match *self {
            Self::Cauchy { scale } => 1.0 / (1.0 + chi2 / (scale * scale)),
            Self::Huber { scale } => {
                if chi2 <= scale * scale {
                    1.0
                } else {
                    scale / chi2.sqrt()
                }
            }
        }
    }

    /// Robust cost `ρ(s)`.
    pub fn rho(&self, chi2: f64) -> f64 {
        match *self {
            Self::Cauchy { scale } => scale * scale * (1.0 + chi2 / (scale * scale)).ln(),
            Self::Huber { scale } => {
                if chi2 <= scale * scale {
                    chi2
                } else {
                    2.0 * scale * chi2.sqrt() - scale * scale
                }
            }
        }
    }
}

fn robust_cost(edges: &[Edge], chi2: &[f64], kernel: Option<RobustKernel>, active: &[bool]) -> f64 {
    edges
        .iter()
        .zip(chi2)
        .zip(active)
        .filter(|(_, a)| **a)
        .map(|((e, &c), _)| match (e.kind, kernel) {
            (EdgeKind::Loop, Some(k)) => k.rho(c),
            _ => c,
        })
        .sum()
}

fn weights_for(
    edges: &[Edge],
    chi2: &[f64],
    kernel: Option<RobustKernel>,
    active: &[bool],
) -> Vec<f64> {
    edges
        .iter()
        .zip(chi2)
        .zip(active)
        .map(|((e, &c), &a)| match (a, e.kind, kernel) {
            (false, _, _) => 0.0,
            (true, EdgeKind::Loop, Some(k)) => k.weight(c),
            _ => 1.0,
        })
        .collect()
}

struct Run<'a> {
    edges: &'a [Edge],
    params: &'a PoseGraphParams,
    iterations: usize,
}

impl Run<'_> {
    fn lm(&mut self, x: &[Sim3], w: &[f64]) -> Result<Vec<Sim3>, GeometryError> {
        let p = self.params;
        let (x, it) = solver::solve(
            x,
            self.edges,
            w,
            p.max_iterations,
            p.initial_lambda,
            p.relative_tolerance,
        )?;
        self.iterations += it;
        Ok(x)
    }

    /// Re-weight at a fixed kernel until the weights change by less than 1e-3 (≤ 10 rounds).
    fn irls(
        &mut self,
        mut x: Vec<Sim3>,
        k: Option<RobustKernel>,
        active: &[bool],
    ) -> Result<Vec<Sim3>, GeometryError> {
        let mut w = weights_for(self.edges, &solver::chi2_all(&x, self.edges), k, active);
        for _ in 0..10 {
            x = self.lm(&x, &w)?;
            let w_new = weights_for(self.edges, &solver::chi2_all(&x, self.edges), k, active);
            let change = w
                .iter()
                .zip(&w_new)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            w = w_new;
            if k.is_none() || change < 1e-3 {
                break;
            }
        }
        Ok(x)
    }
}

pub(super) fn optimize_robust(
    poses: &[Sim3],
    edges: &[Edge],
    params: &PoseGraphParams,
) -> Result<PoseGraphResult, GeometryError> {
    let mut active = vec![true; edges.len()];
    let chi2_0 = solver::chi2_all(poses, edges);
    let initial_cost = robust_cost(edges, &chi2_0, params.kernel, &active);
    let mut run = Run {
        edges,
        params,
        iterations: 0,
    };
    let mut x = poses.to_vec();
    if let Some(k) = params.kernel {
        let c_final = k.scale();
        let max_loop = edges
            .iter()
            .zip(&chi2_0)
            .filter(|(e, _)| e.kind == EdgeKind::Loop)
            .map(|(_, c)| *c)
            .fold(0.0, f64::max);
        let mut c = c_final.max(max_loop.sqrt());
        while c > c_final {
            let chi2 = solver::chi2_all(&x, edges);
            let w = weights_for(edges, &chi2, Some(k.with_scale(c)), &active);
            x = run.lm(&x, &w)?;
            c = (c * 0.5).max(c_final);
        }
    }
    x = run.irls(x, params.kernel, &active)?;
    if let Some(gate) = params.rejection_chi2 {
        let chi2 = solver::chi2_all(&x, edges);
        let mut any = false;
        for ((e, c), a) in edges.iter().zip(&chi2).zip(active.iter_mut()) {
            if e.kind == EdgeKind::Loop && *c > gate {
                *a = false;
                any = true;
            }
        }
        if any {
            x = run.irls(x, params.kernel, &active)?;
        }
    }
    let chi2 = solver::chi2_all(&x, edges);
    let weights = weights_for(edges, &chi2, params.kernel, &active);
    let loops = edges
        .iter()
        .enumerate()
        .filter(|(_, e)| e.kind == EdgeKind::Loop)
        .map(|(k, _)| LoopReport {
            edge: k,
            chi2: chi2[k],
            weight: weights[k],
            status: if !active[k] {
                super::LoopStatus::Rejected
            } else if weights[k] < 0.5 {
                super::LoopStatus::DownWeighted
            } else {
                super::LoopStatus::Accepted
            },
        })
        .collect();
    Ok(PoseGraphResult {
        poses: x,
        iterations: run.iterations,
        initial_cost,
        final_cost: robust_cost(edges, &chi2, params.kernel, &active),
        loops,
    })
}
