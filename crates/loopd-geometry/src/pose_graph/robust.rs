//! Robust kernels on loop edges, annealing and the χ² rejection gate.
//!
//! Kernels act on the squared Mahalanobis norm `s = rᵀΩr`:
//! - Cauchy, scale c: `ρ(s) = c²·ln(1 + s/c²)`, weight `ρ'(s) = 1/(1 + s/c²)`;
//! - Huber, scale c: `ρ(s) = s` for `s ≤ c²`, else `2c√s − c²`; weight `min(1, c/√s)`;
//! - truncated least squares (TLS), threshold c: `ρ(s) = min(s, c²)`, weight 1 or 0, minimised
//!   by graduated non-convexity ([`gnc_weight`]) instead of the annealing below.
//!
//! Solving is iteratively re-weighted least squares: weights from the current χ², then an LM
//! solve with those weights. The kernel scale starts at `max(c, √(max initial loop χ²))` (every
//! loop weight ≥ ½, a nearly convex problem) and halves each round down to `c`, then re-weights at
//! `c` until the weights settle. The rounds above `c` only carry the estimate from one scale's
//! basin into the next, so each is a single LM iteration ([`SCHEDULE`]); only the final
//! re-weighting runs to convergence. This gives the same poses as fully converged rounds (to
//! ~1e-6 m, within the final re-weighting's own tolerance) in a tenth of the iterations. After
//! that, loops with `χ² > gate` are rejected (weight 0) and the re-weighting at `c` runs once
//! more without them. A loop whose final weight is below ½ is
//! reported as down-weighted. With `odometry_gate_chi2`, loops whose innovation against the
//! odometry chain between their nodes exceeds the gate ([`super::consistency`]) are rejected
//! before all of this, and with `pairwise_gate_chi2` the loops outside the largest
//! pairwise-consistent set ([`super::pcm`]) too.

use super::solver::{self, JrInverse, LmSettings, Pattern};
use super::{EdgeKind, LoopReport, PoseGraphParams, PoseGraphResult, RelativeEdge};
use crate::error::GeometryError;
use crate::lie::LieGroup;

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
    /// Truncated least squares with threshold `c` on the Mahalanobis norm (a loop with
    /// `χ² > c²` costs `c²` whatever its error), solved by graduated non-convexity (GNC-TLS,
    /// Yang, Antonante, Tzoumas & Carlone, RA-L 2020): no χ² gate is needed after it.
    TruncatedLeastSquares {
        /// Threshold c (e.g. `√χ²₀.₉₉₉(D)`).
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
            Self::Cauchy { scale }
            | Self::Huber { scale }
            | Self::TruncatedLeastSquares { scale } => scale,
        }
    }

    fn with_scale(&self, c: f64) -> Self {
        match *self {
            Self::Cauchy { .. } => Self::Cauchy { scale: c },
            Self::Huber { .. } => Self::Huber { scale: c },
            Self::TruncatedLeastSquares { .. } => Self::TruncatedLeastSquares { scale: c },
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
            Self::TruncatedLeastSquares { scale } => f64::from(u8::from(chi2 <= scale * scale)),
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
            Self::TruncatedLeastSquares { scale } => chi2.min(scale * scale),
        }
    }
}

/// The GNC weight of a residual with `χ² = s` for the TLS threshold `c²` at continuation
/// parameter μ (Yang et al. 2020, eq. 14): the minimiser over `w ∈ [0, 1]` of the surrogate
/// `w·s + μ(1 − w)c²/(μ + w)`,
/// `w = 1` for `s ≤ μ/(μ+1)·c²`, `w = 0` for `s ≥ (μ+1)/μ·c²`, else `w = c·√(μ(μ+1)/s) − μ`.
/// As μ → 0 the surrogate is convex (every weight near 1 for `s` ≲ `c²/μ`); as μ → ∞ it is
/// TLS itself.
pub fn gnc_weight(s: f64, c2: f64, mu: f64) -> f64 {
    if s <= mu / (mu + 1.0) * c2 {
        1.0
    } else if s >= (mu + 1.0) / mu * c2 {
        0.0
    } else {
        ((c2 * mu * (mu + 1.0) / s).sqrt() - mu).clamp(0.0, 1.0)
    }
}

/// Factor of μ per GNC step (the paper's 1.4).
const GNC_FACTOR: f64 = 1.4;

/// GNC stops when `Σ w(1 − w)` over the loops is below this (the weights are binary).
const GNC_BINARY_TOLERANCE: f64 = 1e-6;

fn robust_cost<G, const D: usize>(
    edges: &[RelativeEdge<G, D>],
    chi2: &[f64],
    kernel: Option<RobustKernel>,
    active: &[bool],
) -> f64 {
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

fn weights_for<G, const D: usize>(
    edges: &[RelativeEdge<G, D>],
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

/// Annealing schedule of the kernel scale (graduated non-convexity).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Schedule {
    /// Factor applied to the kernel scale after each stage (`0.5`: halving).
    pub(super) factor: f64,
    /// Cap on the LM iterations of a stage above the final scale (the stages only carry the
    /// estimate into the basin of the next one; the final re-weighting at the kernel's own scale
    /// runs to [`PoseGraphParams::max_iterations`] and the tolerance).
    pub(super) stage_iterations: usize,
    /// Cap on the LM iterations of each GNC step (each μ) before the last.
    pub(super) gnc_iterations: usize,
}

/// The schedule `optimize` uses: the same scales as [`REFERENCE_SCHEDULE`], one LM iteration at
/// each scale above the final one. Measured on drifted graphs with false loops
/// (`pose_graph::tests`, `benches/pgo.rs --reference`, with [`PoseGraphParams::default`]'s
/// λ₀ = 1e-8): the same poses as the reference to 9e-8 m (1k nodes) and 1.1e-6 m (10k nodes,
/// 385 m of drift), the same loop decisions, with 10× (1k) and 5× (10k) fewer iterations. (With
/// 10 iterations per stage and λ₀ = 1e-4, as before: 194 and 330 iterations, 3× fewer than the
/// reference; with 10 per stage and λ₀ = 1e-8: 149 at 1k; 1 per stage: 53 at 1k, 175 at 10k.)
pub(super) const SCHEDULE: Schedule = Schedule {
    factor: 0.5,
    stage_iterations: 1,
    gnc_iterations: 10,
};

/// The schedule before the speed-up: halve the scale, full LM solve at every stage.
pub(super) const REFERENCE_SCHEDULE: Schedule = Schedule {
    factor: 0.5,
    stage_iterations: usize::MAX,
    gnc_iterations: usize::MAX,
};

struct Run<'a, G, const D: usize> {
    edges: &'a [RelativeEdge<G, D>],
    /// Pattern and symbolic factorisation, shared by every solve.
    pattern: Pattern,
    lm: LmSettings<D>,
    iterations: usize,
}

impl<G: LieGroup<D>, const D: usize> Run<'_, G, D> {
    fn lm(&mut self, x: &[G], w: &[f64]) -> Result<Vec<G>, GeometryError> {
        self.lm_capped(x, w, usize::MAX)
    }

    fn lm_capped(&mut self, x: &[G], w: &[f64], cap: usize) -> Result<Vec<G>, GeometryError> {
        let lm = LmSettings {
            max_iterations: self.lm.max_iterations.min(cap),
            ..self.lm
        };
        let (x, it) = solver::solve(&mut self.pattern, x, self.edges, w, &lm)?;
        self.iterations += it;
        Ok(x)
    }

    /// GNC-TLS from `x`: a plain least-squares solve, then weighted solves (each capped at the
    /// schedule's stage iterations) while μ grows from `c²/(2·max χ² − c²)` by
    /// [`GNC_FACTOR`] until the loop weights are binary; loops ending with weight < ½ are
    /// deactivated, and the inliers are solved once more to convergence.
    fn gnc(
        &mut self,
        mut x: Vec<G>,
        c2: f64,
        active: &mut [bool],
        stage_iterations: usize,
    ) -> Result<Vec<G>, GeometryError> {
        let edges = self.edges;
        let loops: Vec<usize> = (0..edges.len())
            .filter(|&k| edges[k].kind == EdgeKind::Loop && active[k])
            .collect();
        let mut w = weights_for(edges, &solver::chi2_all(&x, edges), None, active);
        x = self.lm(&x, &w)?;
        let chi2 = solver::chi2_all(&x, edges);
        let max_loop = loops.iter().map(|&k| chi2[k]).fold(0.0, f64::max);
        if max_loop > c2 {
            let mut mu = c2 / (2.0 * max_loop - c2);
            for _ in 0..200 {
                let chi2 = solver::chi2_all(&x, edges);
                for &k in &loops {
                    w[k] = gnc_weight(chi2[k], c2, mu);
                }
                x = self.lm_capped(&x, &w, stage_iterations)?;
                let spread: f64 = loops.iter().map(|&k| w[k] * (1.0 - w[k])).sum();
                if spread < GNC_BINARY_TOLERANCE {
                    break;
                }
                mu *= GNC_FACTOR;
            }
            for &k in &loops {
                if w[k] < 0.5 {
                    active[k] = false;
                }
            }
        }
        let w = weights_for(edges, &solver::chi2_all(&x, edges), None, active);
        self.lm(&x, &w)
    }

    /// Re-weight at a fixed kernel until the weights change by less than 1e-3 (≤ 10 rounds).
    fn irls(
        &mut self,
        mut x: Vec<G>,
        k: Option<RobustKernel>,
        active: &[bool],
    ) -> Result<Vec<G>, GeometryError> {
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

/// The robust solve with a given evaluation of `J_r⁻¹`, annealing schedule and settled outliers
/// (`super::optimize_from`; tests compare the closed form with the quadrature reference, and
/// schedules with each other).
pub(super) fn optimize_robust_with<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    params: &PoseGraphParams,
    jr_inverse: JrInverse<D>,
    schedule: &Schedule,
    settled_outliers: &[usize],
) -> Result<PoseGraphResult<G>, GeometryError> {
    let innovations = match params.odometry_gate_chi2 {
        Some(_) => super::consistency::loop_innovations(poses, edges),
        None => vec![None; edges.len()],
    };
    let mut active: Vec<bool> = innovations
        .iter()
        .map(|c| !matches!((c, params.odometry_gate_chi2), (Some(c), Some(gate)) if *c > gate))
        .collect();
    let mut left_out: Vec<usize> = Vec::new();
    if let Some(gate) = params.pairwise_gate_chi2 {
        let keep = super::pcm::consistent_loops(poses, edges, &active, gate);
        for (k, (a, keep)) in active.iter_mut().zip(keep).enumerate() {
            if *a && !keep {
                *a = false;
                left_out.push(k);
            }
        }
    }
    let chi2_0 = solver::chi2_all(poses, edges);
    let initial_cost = robust_cost(edges, &chi2_0, params.kernel, &active);
    let mut run = Run {
        edges,
        pattern: Pattern::new(D, poses.len(), &super::pairs(edges))?,
        lm: LmSettings {
            max_iterations: params.max_iterations,
            initial_lambda: params.initial_lambda,
            relative_tolerance: params.relative_tolerance,
            jr_inverse,
        },
        iterations: 0,
    };
    let mut x = match params.kernel {
        Some(RobustKernel::TruncatedLeastSquares { scale }) => run.gnc(
            poses.to_vec(),
            scale * scale,
            &mut active,
            schedule.gnc_iterations,
        )?,
        _ => {
            // A loop rejected by the previous solve does not set where the annealing starts (see
            // `super::optimize_from`).
            let mut chi2_start = chi2_0.clone();
            for &k in settled_outliers {
                if let Some(c) = chi2_start.get_mut(k) {
                    *c = 0.0;
                }
            }
            run.anneal_and_gate(poses.to_vec(), &chi2_start, params, &mut active, schedule)?
        }
    };
    // A true loop can fail a pairwise test by chance (one pair in a thousand at the 99.9 % gate,
    // and a set of L loops has L²/2 pairs), which leaves it out of the clique: the loops PCM left
    // out that fit the solution within the 99.9 % gate of one loop come back, and the graph is
    // solved again.
    if params.pairwise_gate_chi2.is_some() {
        let gate = super::chi2_999(D);
        let chi2 = solver::chi2_all(&x, edges);
        let back: Vec<usize> = left_out.into_iter().filter(|&k| chi2[k] <= gate).collect();
        if !back.is_empty() {
            for &k in &back {
                active[k] = true;
            }
            let kernel = match params.kernel {
                Some(RobustKernel::TruncatedLeastSquares { .. }) => None,
                k => k,
            };
            x = run.irls(x, kernel, &active)?;
        }
    }
    Ok(report(
        edges,
        x,
        run.iterations,
        initial_cost,
        params,
        &active,
        &innovations,
    ))
}

impl<G: LieGroup<D>, const D: usize> Run<'_, G, D> {
    /// The Cauchy (or Huber) path: anneal the kernel scale from `√(max χ²)` of the loops in
    /// `chi2_0` (their χ² at the initial poses, 0 for those that may not set it) down to its own,
    /// re-weight at it, then deactivate the loops above the χ² gate and re-weight once more
    /// without them.
    fn anneal_and_gate(
        &mut self,
        mut x: Vec<G>,
        chi2_0: &[f64],
        params: &PoseGraphParams,
        active: &mut [bool],
        schedule: &Schedule,
    ) -> Result<Vec<G>, GeometryError> {
        let edges = self.edges;
        if let Some(k) = params.kernel {
            let c_final = k.scale();
            let max_loop = edges
                .iter()
                .zip(chi2_0)
                .zip(active.iter())
                .filter(|((e, _), a)| e.kind == EdgeKind::Loop && **a)
                .map(|((_, c), _)| *c)
                .fold(0.0, f64::max);
            let mut c = c_final.max(max_loop.sqrt());
            while c > c_final {
                let chi2 = solver::chi2_all(&x, edges);
                let w = weights_for(edges, &chi2, Some(k.with_scale(c)), active);
                x = self.lm_capped(&x, &w, schedule.stage_iterations)?;
                c = (c * schedule.factor).max(c_final);
            }
        }
        x = self.irls(x, params.kernel, active)?;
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
                x = self.irls(x, params.kernel, active)?;
            }
        }
        Ok(x)
    }
}

/// The result: each loop's final χ², weight and status (rejected: deactivated by a gate or by
/// GNC; down-weighted: final weight < ½).
fn report<G: LieGroup<D>, const D: usize>(
    edges: &[RelativeEdge<G, D>],
    x: Vec<G>,
    iterations: usize,
    initial_cost: f64,
    params: &PoseGraphParams,
    active: &[bool],
    innovations: &[Option<f64>],
) -> PoseGraphResult<G> {
    let chi2 = solver::chi2_all(&x, edges);
    let weights = weights_for(edges, &chi2, params.kernel, active);
    let loops = edges
        .iter()
        .enumerate()
        .filter(|(_, e)| e.kind == EdgeKind::Loop)
        .map(|(k, _)| LoopReport {
            edge: k,
            chi2: chi2[k],
            weight: weights[k],
            innovation_chi2: innovations[k],
            status: if !active[k] {
                super::LoopStatus::Rejected
            } else if weights[k] < 0.5 {
                super::LoopStatus::DownWeighted
            } else {
                super::LoopStatus::Accepted
            },
        })
        .collect();
    PoseGraphResult {
        final_cost: robust_cost(edges, &chi2, params.kernel, active),
        poses: x,
        iterations,
        initial_cost,
        loops,
    }
}
