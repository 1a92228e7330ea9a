//! Gauss–Newton bundle adjustment over window poses and patch inverse depths (DPVO `fastba`).
//!
//! Unknowns: the `camera_from_world` poses T_i for i ∈ [t0, n) (poses below t0 are fixed; t0 ≥ 1
//! so pose 0 is always fixed) and the inverse depth d_k of every patch with an edge. Each edge
//! (patch k of frame s → frame t) has a measured target pixel q and a weight w; its residual is
//! r = q − π(T_t·T_s⁻¹, X_k) (2-D, full-res px, centre pixel only, as DPVO). The cost is
//! Σ w·ρ_Huber(|r|), solved by iteratively reweighted Gauss–Newton:
//!
//! ```text
//! [B  E] [δξ]   [v]        S = B − E·C⁻¹·Eᵀ (+ damping),   S·δξ = v − E·C⁻¹·w,
//! [Eᵀ C] [δd] = [w]        δd = C⁻¹·(w − Eᵀ·δξ)
//! ```
//!
//! with C diagonal (one inverse depth per patch), the damping `S += I·(1e-4·S + ep)` and
//! `C += λ` (DPVO's values scaled to full-resolution pixels), and the left update
//! T ← Exp(δξ)·T. Residuals are masked, as DPVO does, unless |r| < 128·4 px, Pz > 0.2 and the
//! projection lies within 64·4 px of the image.

use loopd_geometry::{Pinhole, SE3};
use nalgebra::{DMatrix, DVector, Matrix6, Vector2, Vector3, Vector6};

use super::projection::reproject;

/// One measurement: patch `patch` (flat id) observed in frame `target` at pixel `uv`.
#[derive(Debug, Clone, Copy)]
pub struct BaEdge {
    pub patch: usize,
    pub target: usize,
    pub uv: [f64; 2],
    /// Confidence in [0, 1] (0 = ignored).
    pub weight: f64,
}

/// Patch geometry seen by the solver.
#[derive(Debug, Clone, Copy)]
pub struct BaPatch {
    pub source: usize,
    /// Normalised ray (x̄, ȳ, 1) of the patch centre in its source frame.
    pub ray: Vector3<f64>,
}

/// Solver settings.
#[derive(Debug, Clone, Copy)]
pub struct BaOptions {
    pub iterations: usize,
    pub huber_px: f64,
    /// Image size (for DPVO's out-of-image mask).
    pub width: f64,
    pub height: f64,
    /// Weight λ (px² per unit² of inverse depth) of a prior `λ/2·(d_k − d̄)²` pulling every
    /// patch inverse depth towards the median d̄ of the solve's patch depths (taken at its start;
    /// patches sharing one initial depth count once, see `solve`).
    /// 0 = none, as DPVO. Under rotation-only motion the reprojections do not depend on depth,
    /// and without it depths drift to the clamp; with parallax the data outweighs it.
    pub depth_prior: f64,
}

/// Summary of a solve: robust cost before the first and after the last iteration.
#[derive(Debug, Clone, Copy, Default)]
pub struct BaStats {
    pub cost_before: f64,
    pub cost_after: f64,
    pub valid_edges: usize,
}

const RES: f64 = super::config::DPVO_RES;
const POSE_DAMP_REL: f64 = 1e-4;
const POSE_DAMP_ABS: f64 = 1.0 * RES * RES;
const DEPTH_DAMP: f64 = 1e-4 * RES * RES;
const MIN_INV_DEPTH: f64 = 1e-3;
const MAX_INV_DEPTH: f64 = 10.0;

fn huber_weight(r: f64, k: f64) -> f64 {
    if r <= k { 1.0 } else { k / r }
}

fn huber_cost(r: f64, k: f64) -> f64 {
    if r <= k {
        0.5 * r * r
    } else {
        k * (r - 0.5 * k)
    }
}

/// Residual of one edge, `None` when masked.
fn residual(
    k: &Pinhole,
    opts: &BaOptions,
    poses: &[SE3],
    patches: &[BaPatch],
    depths: &[f64],
    e: &BaEdge,
) -> Option<(super::projection::Reprojection, Vector2<f64>)> {
    let p = &patches[e.patch];
    let t_from_s = poses[e.target] * poses[p.source].inverse();
    let rep = reproject(k, &t_from_s, &p.ray, depths[e.patch]);
    let r = Vector2::new(e.uv[0] - rep.pixel.x, e.uv[1] - rep.pixel.y);
    let m = 64.0 * RES;
    let ok = rep.z > 0.2
        && r.norm() < 128.0 * RES
        && rep.pixel.x > -m
        && rep.pixel.y > -m
        && rep.pixel.x < opts.width + m
        && rep.pixel.y < opts.height + m
        && r.x.is_finite()
        && r.y.is_finite();
    ok.then_some((rep, r))
}

/// Robust cost of the current state (edges with weight > 0 that are not masked).
pub fn cost(
    k: &Pinhole,
    opts: &BaOptions,
    poses: &[SE3],
    patches: &[BaPatch],
    depths: &[f64],
    edges: &[BaEdge],
) -> (f64, usize) {
    let mut c = 0.0;
    let mut n = 0;
    for e in edges.iter().filter(|e| e.weight > 0.0) {
        if let Some((_, r)) = residual(k, opts, poses, patches, depths, e) {
            c += e.weight * huber_cost(r.norm(), opts.huber_px);
            n += 1;
        }
    }
    (c, n)
}

/// Run `opts.iterations` Gauss–Newton steps in place. `edges` must be grouped by patch.
pub fn solve(
    k: &Pinhole,
    opts: &BaOptions,
    poses: &mut [SE3],
    t0: usize,
    patches: &[BaPatch],
    depths: &mut [f64],
    edges: &[BaEdge],
) -> BaStats {
    let n = poses.len();
    let t0 = t0.max(1).min(n);
    let np = n - t0;
    let (cost_before, _) = cost(k, opts, poses, patches, depths, edges);
    let var = |i: usize| (i >= t0).then(|| i - t0);
    let prior_mean = if opts.depth_prior > 0.0 {
        // Edges are grouped by patch, so `dedup` keeps one value per patch, and one per run of
        // neighbouring patches with the same depth: a new frame's patches, which all start at
        // one initial depth, count once, and d̄ follows the depths the adjustment has refined.
        // (A plain median over every patch measured worse: `tools/bench-vo.sh` median ATE
        // 0.0537 m against 0.0490 m.)
        let mut ds: Vec<f64> = edges.iter().map(|e| depths[e.patch]).collect();
        ds.dedup();
        ds.sort_by(f64::total_cmp);
        ds.get(ds.len() / 2).copied()
    } else {
        None
    };
    for _ in 0..opts.iterations {
        let mut b = DMatrix::<f64>::zeros(6 * np, 6 * np);
        let mut v = DVector::<f64>::zeros(6 * np);
        let mut s_mat = DMatrix::<f64>::zeros(6 * np, 6 * np);
        let mut y = DVector::<f64>::zeros(6 * np);
        // Per patch: (C, w, E blocks by pose variable).
        struct PatchAcc {
            patch: usize,
            c: f64,
            w: f64,
            e: Vec<(usize, Vector6<f64>)>,
        }
        let mut accs: Vec<PatchAcc> = Vec::new();
        let add_e = |acc: &mut PatchAcc, vi: usize, val: Vector6<f64>| {
            if let Some(slot) = acc.e.iter_mut().find(|(i, _)| *i == vi) {
                slot.1 += val;
            } else {
                acc.e.push((vi, val));
            }
        };
        for e in edges.iter().filter(|e| e.weight > 0.0) {
            let Some((rep, r)) = residual(k, opts, poses, patches, depths, e) else {
                continue;
            };
            let w = e.weight * huber_weight(r.norm(), opts.huber_px);
            if accs.last().is_none_or(|a| a.patch != e.patch) {
                accs.push(PatchAcc {
                    patch: e.patch,
                    c: 0.0,
                    w: 0.0,
                    e: Vec::new(),
                });
            }
            let acc = accs.last_mut().expect("pushed above");
            acc.c += w * rep.j_depth.dot(&rep.j_depth);
            acc.w += w * rep.j_depth.dot(&r);
            let vt = var(e.target);
            let vs = var(patches[e.patch].source);
            if vt == vs {
                // Self-edge or both fixed: the pose Jacobians cancel (or are unused).
                if let Some(vi) = vt {
                    let j = rep.j_target + rep.j_source;
                    add_block(&mut b, &mut v, vi, vi, &j, &j, w, &r);
                    add_e(acc, vi, w * j.transpose() * rep.j_depth);
                }
                continue;
            }
            if let Some(ti) = vt {
                add_block(&mut b, &mut v, ti, ti, &rep.j_target, &rep.j_target, w, &r);
                add_e(acc, ti, w * rep.j_target.transpose() * rep.j_depth);
            }
            if let Some(si) = vs {
                add_block(&mut b, &mut v, si, si, &rep.j_source, &rep.j_source, w, &r);
                add_e(acc, si, w * rep.j_source.transpose() * rep.j_depth);
            }
            if let (Some(ti), Some(si)) = (vt, vs) {
                let cross: Matrix6<f64> = w * rep.j_target.transpose() * rep.j_source;
                let mut blk = b.fixed_view_mut::<6, 6>(6 * ti, 6 * si);
                blk += cross;
                let mut blk = b.fixed_view_mut::<6, 6>(6 * si, 6 * ti);
                blk += cross.transpose();
            }
        }
        if let Some(dm) = prior_mean {
            for acc in &mut accs {
                acc.c += opts.depth_prior;
                acc.w += opts.depth_prior * (dm - depths[acc.patch]);
            }
        }
        // Schur complement on the depths.
        s_mat.copy_from(&b);
        y.copy_from(&v);
        let mut q = vec![0.0; accs.len()];
        for (ai, acc) in accs.iter().enumerate() {
            q[ai] = 1.0 / (acc.c + DEPTH_DAMP);
            for &(i, ei) in &acc.e {
                let mut yi = y.fixed_rows_mut::<6>(6 * i);
                yi -= ei * (q[ai] * acc.w);
                for &(j, ej) in &acc.e {
                    let mut blk = s_mat.fixed_view_mut::<6, 6>(6 * i, 6 * j);
                    blk -= ei * ej.transpose() * q[ai];
                }
            }
        }
        let mut dxi = DVector::<f64>::zeros(6 * np);
        if np > 0 {
            for i in 0..6 * np {
                s_mat[(i, i)] += POSE_DAMP_REL * s_mat[(i, i)] + POSE_DAMP_ABS;
            }
            if let Some(ch) = s_mat.clone().cholesky() {
                dxi = ch.solve(&y);
            } else {
                break;
            }
        }
        for (ai, acc) in accs.iter().enumerate() {
            let mut rhs = acc.w;
            for &(i, ei) in &acc.e {
                rhs -= ei.dot(&dxi.fixed_rows::<6>(6 * i));
            }
            let d = &mut depths[acc.patch];
            *d = (*d + q[ai] * rhs).clamp(MIN_INV_DEPTH, MAX_INV_DEPTH);
        }
        for i in 0..np {
            let xi: Vector6<f64> = dxi.fixed_rows::<6>(6 * i).into_owned();
            poses[t0 + i] = SE3::exp(&xi) * poses[t0 + i];
        }
    }
    let (cost_after, valid_edges) = cost(k, opts, poses, patches, depths, edges);
    BaStats {
        cost_before,
        cost_after,
        valid_edges,
    }
}

#[allow(clippy::too_many_arguments)]
fn add_block(
    b: &mut DMatrix<f64>,
    v: &mut DVector<f64>,
    i: usize,
    j: usize,
    ji: &nalgebra::Matrix2x6<f64>,
    jj: &nalgebra::Matrix2x6<f64>,
    w: f64,
    r: &Vector2<f64>,
) {
    let mut blk = b.fixed_view_mut::<6, 6>(6 * i, 6 * j);
    blk += w * ji.transpose() * jj;
    let mut vi = v.fixed_rows_mut::<6>(6 * i);
    vi += w * ji.transpose() * r;
}
