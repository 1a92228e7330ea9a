//! Alignment, APE and RPE (translation part) with evo's statistics.
//!
//! - Alignment (evo `PosePath3D.align`): Umeyama on positions only, estimate → reference, then
//!   the estimate's translations are multiplied by `s` and every pose is left-multiplied by
//!   `[R|t]`.
//! - APE translation: `e_k = ‖p_est,k − p_ref,k‖` over all associated poses.
//! - RPE translation: for index pairs `(i, j)` chosen on the (aligned) estimate as evo does by
//!   default (`--pairs_from_reference` off), or on the reference (every `delta` frames, or
//!   each time the travelled path reaches `delta` metres, evo ≥ 1.3x: the first pose always starts
//!   a pair; with `--all_pairs` every pose starts one, [`pose_pairs`]),
//!   `E = (Q_i⁻¹Q_j)⁻¹·(P_i⁻¹P_j)` with Q reference and P estimate and `e = ‖t(E)‖`. The inverse
//!   is evo's `se3_inverse` (`[Rᵀ, −Rᵀt]`).
//! - Statistics: rmse `√(Σe²/n)`, mean, median, population std, min, max, sse `Σe²`.

use loopd_geometry::umeyama;
use nalgebra::{Matrix3, Matrix4};
use serde::Serialize;

use crate::error::EvalError;
use crate::trajectory::Trajectory;

/// Alignment of the estimate onto the reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// No alignment.
    None,
    /// Rigid (SE(3)) Umeyama.
    Se3,
    /// Similarity (Sim(3)) Umeyama.
    Sim3,
}

/// Unit of the RPE delta.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DeltaUnit {
    /// Frames (index distance).
    #[value(name = "f")]
    Frames,
    /// Metres of travelled reference path.
    #[value(name = "m")]
    Meters,
}

/// evo's statistics of an error array.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stats {
    /// √(mean e²).
    pub rmse: f64,
    /// Mean.
    pub mean: f64,
    /// Median (mean of the two middle values for even n).
    pub median: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
    /// Σ e².
    pub sse: f64,
}

impl Stats {
    /// Statistics of `e` (must be non-empty).
    pub fn from_errors(e: &[f64]) -> Self {
        let n = e.len() as f64;
        let sse: f64 = e.iter().map(|v| v * v).sum();
        let mean = e.iter().sum::<f64>() / n;
        let var = e.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        let mut s = e.to_vec();
        s.sort_by(f64::total_cmp);
        let m = s.len();
        let median = if m % 2 == 1 {
            s[m / 2]
        } else {
            0.5 * (s[m / 2 - 1] + s[m / 2])
        };
        Self {
            rmse: (sse / n).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: s[0],
            max: s[m - 1],
            sse,
        }
    }
}

/// Result of a metric.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MetricResult {
    /// Statistics.
    pub stats: Stats,
    /// Number of associated poses (APE) or pose pairs (RPE).
    pub num_pairs: usize,
    /// Alignment scale (1 without Sim(3)).
    pub alignment_scale: f64,
    /// 4×4 alignment `reference_from_estimate` (row-major), scale included.
    pub alignment: [[f64; 4]; 4],
    /// Per-pose or per-pair errors (m).
    pub errors: Vec<f64>,
}

/// Aligns `est` onto `reference` (positions only); returns the aligned estimate and the 4×4
/// `reference_from_estimate` similarity.
pub fn align(
    reference: &Trajectory,
    est: &Trajectory,
    how: Alignment,
) -> Result<(Trajectory, Matrix4<f64>), EvalError> {
    if how == Alignment::None {
        return Ok((est.clone(), Matrix4::identity()));
    }
    let sim = umeyama(
        &est.positions(),
        &reference.positions(),
        how == Alignment::Sim3,
    )?;
    let r: Matrix3<f64> = sim.rotation_matrix();
    let mut rigid = Matrix4::identity();
    rigid.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    rigid
        .fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&sim.translation);
    let poses = est
        .poses
        .iter()
        .map(|p| {
            let mut q = *p;
            for k in 0..3 {
                q[(k, 3)] *= sim.scale;
            }
            rigid * q
        })
        .collect();
    Ok((
        Trajectory {
            stamps: est.stamps.clone(),
            poses,
        },
        sim.to_matrix(),
    ))
}

fn to_rows(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    let mut a = [[0.0; 4]; 4];
    for (i, row) in a.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    a
}

/// APE on the translation part of already associated trajectories.
pub fn ape_translation(
    reference: &Trajectory,
    est: &Trajectory,
    how: Alignment,
) -> Result<MetricResult, EvalError> {
    if reference.len() != est.len() {
        return Err(EvalError::LengthMismatch(reference.len(), est.len()));
    }
    let (aligned, t) = align(reference, est, how)?;
    let errors: Vec<f64> = aligned
        .positions()
        .iter()
        .zip(reference.positions())
        .map(|(a, b)| (a - b).norm())
        .collect();
    if errors.is_empty() {
        return Err(EvalError::NoPairs(0.0));
    }
    let s = t.fixed_view::<3, 3>(0, 0).determinant().cbrt();
    Ok(MetricResult {
        stats: Stats::from_errors(&errors),
        num_pairs: errors.len(),
        alignment_scale: s,
        alignment: to_rows(&t),
        errors,
    })
}

/// evo's `se3_inverse`: `[Rᵀ, −Rᵀt]`.
fn se3_inverse(p: &Matrix4<f64>) -> Matrix4<f64> {
    let rt = p.fixed_view::<3, 3>(0, 0).transpose();
    let t = p.fixed_view::<3, 1>(0, 3).into_owned();
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-rt * t));
    m
}

/// Which pose pairs an RPE compares (evo's `--delta`, `--delta_unit`, `--all_pairs`,
/// `--delta_tol`, `--pairs_from_reference`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairSelection {
    /// Distance between the poses of a pair.
    pub delta: f64,
    /// Unit of `delta`.
    pub unit: DeltaUnit,
    /// Every pose starts a pair (overlapping pairs) instead of consecutive, disjoint ones.
    pub all_pairs: bool,
    /// With `all_pairs` and metres: a pair's path may differ from `delta` by `delta_tol · delta`
    /// (evo's relative `--delta_tol`, default 0.1).
    pub delta_tol: f64,
    /// Choose pairs on the reference instead of the aligned estimate.
    pub from_reference: bool,
}

impl PairSelection {
    /// Consecutive pairs `delta` apart, chosen on the estimate (evo's defaults).
    pub fn consecutive(delta: f64, unit: DeltaUnit) -> Self {
        Self {
            delta,
            unit,
            all_pairs: false,
            delta_tol: 0.1,
            from_reference: false,
        }
    }
}

/// Index pairs for a delta, as evo's `filter_pairs_by_index` / `filter_pairs_by_path`.
///
/// Consecutive (`all_pairs = false`): frames `0, δ, 2δ, …`; metres: a pose each time the path
/// since the last one reaches δ, starting at pose 0; pairs are neighbours in that list.
/// All pairs: frames `(i, i + δ)` for every `i`; metres: for every `i < n − 1` the `j > i` whose
/// path from `i` is nearest to δ, kept when within `tol_abs` of it.
pub fn pose_pairs(
    traj: &Trajectory,
    delta: f64,
    unit: DeltaUnit,
    all_pairs: Option<f64>,
) -> Result<Vec<(usize, usize)>, EvalError> {
    let n = traj.len();
    let pairs: Vec<(usize, usize)> = match unit {
        DeltaUnit::Frames => {
            if !(delta >= 1.0 && delta.fract() == 0.0) {
                return Err(EvalError::InvalidArgument(format!(
                    "frame delta must be a positive integer, got {delta}"
                )));
            }
            let d = delta as usize;
            if all_pairs.is_some() {
                (0..n.saturating_sub(d)).map(|i| (i, i + d)).collect()
            } else {
                let ids: Vec<usize> = (0..n).step_by(d).collect();
                ids.windows(2).map(|w| (w[0], w[1])).collect()
            }
        }
        DeltaUnit::Meters => {
            if delta.is_nan() || delta <= 0.0 {
                return Err(EvalError::InvalidArgument(format!(
                    "metre delta must be > 0, got {delta}"
                )));
            }
            match all_pairs {
                Some(tol_abs) => all_path_pairs(traj, delta, tol_abs)?,
                None => {
                    let pos = traj.positions();
                    let mut ids = vec![0];
                    let mut path = 0.0;
                    for i in 1..pos.len() {
                        path += (pos[i] - pos[i - 1]).norm();
                        if path >= delta {
                            ids.push(i);
                            path = 0.0;
                        }
                    }
                    ids.windows(2).map(|w| (w[0], w[1])).collect()
                }
            }
        }
    };
    if pairs.is_empty() {
        return Err(EvalError::NoPairs(delta));
    }
    Ok(pairs)
}

/// evo's `filter_pairs_by_path(all_pairs=True)`: for every `i < n − 1` the first `j > i` with the
/// smallest `|path(i, j) − δ|` (numpy's argmin keeps the first of equal values), kept when within
/// `tol_abs`.
fn all_path_pairs(
    traj: &Trajectory,
    delta: f64,
    tol_abs: f64,
) -> Result<Vec<(usize, usize)>, EvalError> {
    if tol_abs.is_nan() || tol_abs < 0.0 {
        return Err(EvalError::InvalidArgument(format!(
            "the metre delta's tolerance must be >= 0, got {tol_abs}"
        )));
    }
    let pos = traj.positions();
    let mut dist = vec![0.0; pos.len()];
    for i in 1..pos.len() {
        dist[i] = dist[i - 1] + (pos[i] - pos[i - 1]).norm();
    }
    let mut pairs = Vec::new();
    for i in 0..dist.len().saturating_sub(1) {
        let mut best = (i + 1, f64::INFINITY);
        for (j, d) in dist.iter().enumerate().skip(i + 1) {
            let off = (d - dist[i] - delta).abs();
            if off < best.1 {
                best = (j, off);
            }
        }
        if best.1 <= tol_abs {
            pairs.push((i, best.0));
        }
    }
    Ok(pairs)
}

/// What an RPE measures of the relative error `E = (Q_i⁻¹Q_j)⁻¹ (P_i⁻¹P_j)` of a pair (`Q`
/// reference, `P` aligned estimate), as evo's `--pose_relation`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PoseRelation {
    /// `‖t(E)‖`, trajectory units (evo `trans_part`).
    #[value(name = "trans_part")]
    TransPart,
    /// The rotation angle of `E`, degrees (evo `angle_deg`).
    #[value(name = "angle_deg")]
    AngleDeg,
}

/// Rotation angle of the 3×3 block of `e`, radians, as `atan2(‖v‖, (tr R − 1)/2)` with
/// `v = (R₃₂−R₂₃, R₁₃−R₃₁, R₂₁−R₁₂)/2` (= sin θ·axis): accurate near 0 where `acos` is not.
fn rotation_angle(e: &Matrix4<f64>) -> f64 {
    let v = nalgebra::Vector3::new(
        e[(2, 1)] - e[(1, 2)],
        e[(0, 2)] - e[(2, 0)],
        e[(1, 0)] - e[(0, 1)],
    ) * 0.5;
    let c = (e[(0, 0)] + e[(1, 1)] + e[(2, 2)] - 1.0) * 0.5;
    v.norm().atan2(c)
}

/// RPE of already associated trajectories for a [`PoseRelation`], over the pairs `select`
/// chooses: on the aligned estimate unless `from_reference` (evo's default is the estimate).
pub fn rpe(
    reference: &Trajectory,
    est: &Trajectory,
    how: Alignment,
    select: PairSelection,
    relation: PoseRelation,
) -> Result<MetricResult, EvalError> {
    if reference.len() != est.len() {
        return Err(EvalError::LengthMismatch(reference.len(), est.len()));
    }
    let (aligned, t) = align(reference, est, how)?;
    let pairs = pose_pairs(
        if select.from_reference {
            reference
        } else {
            &aligned
        },
        select.delta,
        select.unit,
        select.all_pairs.then_some(select.delta_tol * select.delta),
    )?;
    let errors: Vec<f64> = pairs
        .iter()
        .map(|&(i, j)| {
            let q = se3_inverse(&reference.poses[i]) * reference.poses[j];
            let p = se3_inverse(&aligned.poses[i]) * aligned.poses[j];
            let e = se3_inverse(&q) * p;
            match relation {
                PoseRelation::TransPart => e.fixed_view::<3, 1>(0, 3).norm(),
                PoseRelation::AngleDeg => rotation_angle(&e).to_degrees(),
            }
        })
        .collect();
    let s = t.fixed_view::<3, 3>(0, 0).determinant().cbrt();
    Ok(MetricResult {
        stats: Stats::from_errors(&errors),
        num_pairs: errors.len(),
        alignment_scale: s,
        alignment: to_rows(&t),
        errors,
    })
}
