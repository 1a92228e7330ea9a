//! Weighted Levenberg–Marquardt on the Sim(3) pose graph with a sparse Cholesky solve (faer).
//!
//! For fixed edge weights `w_e` it minimises `Σ_e w_e·r_eᵀΩ_e r_e` over right perturbations of
//! nodes 1..n (node 0 fixed). The normal equations `H·δ = −g` with
//! `H = Σ w·JᵀΩJ`, `g = Σ w·JᵀΩr` are assembled block-wise into the lower triangle of a sparse
//! matrix whose pattern (and symbolic factorisation) is computed once; Marquardt damping
//! `H_kk ← (1 + λ)·H_kk` is applied to the diagonal.

use faer::Side;
use faer::linalg::solvers::Solve;
use faer::prelude::*;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use nalgebra::SVector;

use super::Edge;
use crate::error::GeometryError;
use crate::lie::relative_residual;
use crate::sim3::{Matrix7, Sim3, Vector7};

/// Residual `Log(z⁻¹·T_i⁻¹·T_j)` without Jacobians.
pub(crate) fn residual(poses: &[Sim3], e: &Edge) -> Vector7 {
    e.i_from_j
        .inverse()
        .compose(&poses[e.i].inverse().compose(&poses[e.j]))
        .log()
}

/// `rᵀΩr` of every edge.
pub(crate) fn chi2_all(poses: &[Sim3], edges: &[Edge]) -> Vec<f64> {
    edges
        .iter()
        .map(|e| {
            let r = residual(poses, e);
            (r.transpose() * e.information * r)[(0, 0)]
        })
        .collect()
}

fn weighted_cost(chi2: &[f64], weights: &[f64]) -> f64 {
    chi2.iter().zip(weights).map(|(c, w)| c * w).sum()
}

/// Sparsity pattern of the lower triangle, and where each block's values go.
struct Pattern {
    symbolic: SymbolicSparseColMat<usize>,
    argsort: Argsort<usize>,
    llt_symbolic: SymbolicLlt<usize>,
    n_free: usize,
}

/// Number of lower-triangle entries of one 7×7 diagonal block.
const DIAG_NNZ: usize = 28;

impl Pattern {
    fn new(n_nodes: usize, edges: &[Edge]) -> Result<Self, GeometryError> {
        let n_free = n_nodes - 1;
        let dim = 7 * n_free;
        let mut idx = Vec::with_capacity(n_free * DIAG_NNZ + edges.len() * 49);
        for b in 0..n_free {
            for c in 0..7 {
                for r in c..7 {
                    idx.push(Pair::new(7 * b + r, 7 * b + c));
                }
            }
        }
        for e in edges {
            if let Some((hi, lo)) = off_block(e) {
                for c in 0..7 {
                    for r in 0..7 {
                        idx.push(Pair::new(7 * hi + r, 7 * lo + c));
                    }
                }
            }
        }
        let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(dim, dim, &idx)
            .map_err(|e| GeometryError::Solver(format!("sparsity pattern: {e:?}")))?;
        let llt_symbolic = SymbolicLlt::try_new(symbolic.rb(), Side::Lower)
            .map_err(|e| GeometryError::Solver(format!("symbolic Cholesky: {e:?}")))?;
        Ok(Self {
            symbolic,
            argsort,
            llt_symbolic,
            n_free,
        })
    }
}

/// Free-node block indices `(hi, lo)` of an edge's off-diagonal block, if both nodes are free.
fn off_block(e: &Edge) -> Option<(usize, usize)> {
    if e.i == 0 || e.j == 0 {
        return None;
    }
    let (a, b) = (e.i - 1, e.j - 1);
    Some(if a > b { (a, b) } else { (b, a) })
}

/// Linear system at the current poses: diagonal blocks, per-edge off-diagonal blocks, gradient.
struct System {
    diag: Vec<Matrix7>,
    off: Vec<Matrix7>,
    grad: Vec<Vector7>,
}

fn linearize(poses: &[Sim3], edges: &[Edge], weights: &[f64]) -> Result<System, GeometryError> {
    let n_free = poses.len() - 1;
    let mut sys = System {
        diag: vec![Matrix7::zeros(); n_free],
        off: vec![Matrix7::zeros(); edges.len()],
        grad: vec![Vector7::zeros(); n_free],
    };
    for (k, (e, &w)) in edges.iter().zip(weights).enumerate() {
        if w == 0.0 {
            continue;
        }
        let rr = relative_residual(&poses[e.i], &poses[e.j], &e.i_from_j)
            .ok_or_else(|| GeometryError::Solver(format!("edge {k}: singular Jacobian")))?;
        let om = e.information * w;
        let (ji_t_om, jj_t_om) = (rr.d_i.transpose() * om, rr.d_j.transpose() * om);
        if e.i > 0 {
            sys.diag[e.i - 1] += ji_t_om * rr.d_i;
            sys.grad[e.i - 1] += ji_t_om * rr.residual;
        }
        if e.j > 0 {
            sys.diag[e.j - 1] += jj_t_om * rr.d_j;
            sys.grad[e.j - 1] += jj_t_om * rr.residual;
        }
        if let Some((hi, _)) = off_block(e) {
            // Block (hi, lo) = J_hiᵀ Ω J_lo.
            sys.off[k] = if hi == e.i - 1 {
                ji_t_om * rr.d_j
            } else {
                jj_t_om * rr.d_i
            };
        }
    }
    Ok(sys)
}

fn solve_damped(
    pat: &Pattern,
    sys: &System,
    edges: &[Edge],
    lambda: f64,
) -> Result<Vec<Vector7>, GeometryError> {
    let mut vals = Vec::with_capacity(pat.n_free * DIAG_NNZ + edges.len() * 49);
    for d in &sys.diag {
        for c in 0..7 {
            for r in c..7 {
                let v = d[(r, c)];
                vals.push(if r == c {
                    v * (1.0 + lambda) + 1e-12
                } else {
                    v
                });
            }
        }
    }
    for (e, blk) in edges.iter().zip(&sys.off) {
        if off_block(e).is_some() {
            for c in 0..7 {
                for r in 0..7 {
                    vals.push(blk[(r, c)]);
                }
            }
        }
    }
    let mat = SparseColMat::new_from_argsort(pat.symbolic.clone(), &pat.argsort, &vals)
        .map_err(|e| GeometryError::Solver(format!("assembly: {e:?}")))?;
    let llt = Llt::try_new_with_symbolic(pat.llt_symbolic.clone(), mat.rb(), Side::Lower)
        .map_err(|e| GeometryError::Solver(format!("numeric Cholesky: {e:?}")))?;
    let mut rhs = Mat::<f64>::from_fn(7 * pat.n_free, 1, |i, _| -sys.grad[i / 7][i % 7]);
    llt.solve_in_place(rhs.as_mut());
    Ok((0..pat.n_free)
        .map(|b| SVector::<f64, 7>::from_fn(|r, _| rhs[(7 * b + r, 0)]))
        .collect())
}

/// Runs LM with fixed weights from `poses`; returns the new poses and the iterations used.
pub(crate) fn solve(
    poses: &[Sim3],
    edges: &[Edge],
    weights: &[f64],
    max_iterations: usize,
    initial_lambda: f64,
    relative_tolerance: f64,
) -> Result<(Vec<Sim3>, usize), GeometryError> {
    let mut x = poses.to_vec();
    if x.len() < 2 {
        return Ok((x, 0));
    }
    let pat = Pattern::new(x.len(), edges)?;
    let mut cost = weighted_cost(&chi2_all(&x, edges), weights);
    let mut lambda = initial_lambda;
    let mut it = 0;
    while it < max_iterations {
        it += 1;
        let sys = linearize(&x, edges, weights)?;
        let mut accepted = false;
        for _ in 0..20 {
            let delta = solve_damped(&pat, &sys, edges, lambda)?;
            let mut cand = x.clone();
            for (k, d) in delta.iter().enumerate() {
                cand[k + 1] = x[k + 1].compose(&Sim3::exp(d));
            }
            let new_cost = weighted_cost(&chi2_all(&cand, edges), weights);
            if new_cost.is_finite() && new_cost <= cost {
                let rel = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
                x = cand;
                cost = new_cost;
                lambda = (lambda / 3.0).max(1e-12);
                accepted = true;
                if rel < relative_tolerance {
                    return Ok((x, it));
                }
                break;
            }
            lambda *= 4.0;
        }
        if !accepted {
            break; // no decrease possible: converged to numerical precision
        }
    }
    Ok((x, it))
}
