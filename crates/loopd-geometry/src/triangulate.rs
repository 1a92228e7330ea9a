//! Structure-only triangulation of keypoints hosted in one keyframe, with the poses held fixed.
//!
//! This is the small bundle adjustment of DPV-SLAM's `estimate_3d_keypoints`: every matched
//! keypoint of keyframe `i` (the *host*) gets one unknown, the inverse depth `ρ` along its host
//! ray, and is refined against its pixels in the neighbouring keyframes `i−1`, `i+1` (the
//! *observers*), whose odometry poses are **not** changed.
//!
//! # Model
//! With pinhole intrinsics `K` and host pixel `(u, v)`, the host bearing is
//! `b = K⁻¹·[u, v, 1]ᵀ = [(u − cx)/fx, (v − cy)/fy, 1]ᵀ` and the point in the host camera is
//! `X_h = b / ρ` (so its depth, the camera-frame `z`, is `1/ρ`). With
//! `obs_from_host = world_from_obs⁻¹ · world_from_host = (R, t)` the point in observer `j` is
//! `X_j = R·b/ρ + t`. Projection is scale-invariant, so the residual is written on the
//! homogeneous point `q_j(ρ) = ρ·X_j = R·b + ρ·t`, which stays finite as `ρ → 0` (points at
//! infinity):
//!
//! `r_j(ρ) = π(q_j(ρ)) − uv_j` (pixels),  `π(q) = [fx·q_x/q_z + cx, fy·q_y/q_z + cy]`,
//!
//! `∂r_j/∂ρ = ∂π/∂q · t`,  `∂π/∂q = [[fx/q_z, 0, −fx·q_x/q_z²], [0, fy/q_z, −fy·q_y/q_z²]]`.
//!
//! The host pixel itself is taken as exact (its residual is zero by construction), as in DPVO's
//! patch graph.
//!
//! # Method
//! 1. **Ray parallax** (from the measurements only): the largest angle between the host bearing
//!    and an observer bearing rotated into the host frame. Below `min_parallax_deg` the depth is
//!    unobservable (pure rotation, a point at infinity) → [`TriangulationReject::Parallax`].
//! 2. **Linear initialisation** in inverse depth (a DLT with one unknown): the observer bearing
//!    `f_j` (unit) must be parallel to `q_j`, `f_j × (R·b + ρ·t) = 0`, solved in least squares:
//!    `ρ₀ = −Σ (f_j×R b)·(f_j×t) / Σ ‖f_j×t‖²`. A caller-supplied `init_inv_depth` (e.g. the
//!    odometry's patch depth) is used instead when it is positive and in front of every observer.
//! 3. **Levenberg–Marquardt on ρ** (scalar normal equations `H = Σ‖J_j‖²`, `g = Σ J_jᵀ r_j`,
//!    `δ = −g / (H·(1 + λ))`), for at most `iterations` steps, stopping once `|δ| ≤ 1e-13·ρ`. A step is kept only if the
//!    cost `½ Σ ‖r_j‖²` does not grow and the point stays in front of every observer; `ρ` is
//!    clamped positive (a step to `ρ ≤ 0` becomes `ρ ← ρ/10`).
//! 4. **Checks, in this order:** host depth `1/ρ ∈ [min_depth, max_depth]`
//!    ([`TriangulationReject::Depth`]); depth in every observer `> 0`
//!    ([`TriangulationReject::BehindObserver`]); the largest observer reprojection error
//!    `< max_reprojection_px` ([`TriangulationReject::Reprojection`]); the parallax *at the
//!    point*, the largest angle between `X − C_host` and `X − C_obs`, `≥ min_parallax_deg`
//!    ([`TriangulationReject::Parallax`]).
//!
//! # Units and conventions
//! Pixels for image coordinates and reprojection errors, degrees for parallax. Depths and
//! translations are in the trajectory's units: monocular scale is arbitrary, so
//! [`TriangulationParams::min_depth`]/[`TriangulationParams::max_depth`] have no fixed metric
//! meaning; the server sets them relative to the median scene depth of the host keyframe with
//! [`TriangulationParams::for_median_depth`]. Poses are given as `world_from_camera` [`SE3`]s
//! (camera coordinates → world), following the crate convention.

use nalgebra::{Matrix3, Vector2, Vector3};
use thiserror::Error;

use crate::se3::SE3;

pub use crate::camera::Pinhole;

/// Factor of the median scene depth giving [`TriangulationParams::min_depth`] in
/// [`TriangulationParams::for_median_depth`].
pub const NEAR_DEPTH_FACTOR: f64 = 0.02;
/// Factor of the median scene depth giving [`TriangulationParams::max_depth`] in
/// [`TriangulationParams::for_median_depth`].
pub const FAR_DEPTH_FACTOR: f64 = 50.0;

/// Acceptance thresholds and solver settings (see the module docs for the order of the checks).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangulationParams {
    /// A point is rejected if its largest observer reprojection error is `≥` this (px).
    pub max_reprojection_px: f64,
    /// Smallest accepted host depth `1/ρ` (trajectory units, `> 0`).
    pub min_depth: f64,
    /// Largest accepted host depth `1/ρ` (trajectory units). Monocular scale is arbitrary, so
    /// the server sets the range relative to the median scene depth
    /// ([`TriangulationParams::for_median_depth`]).
    pub max_depth: f64,
    /// Maximum Levenberg–Marquardt linearisations (DPV-SLAM runs a handful; 6–10).
    pub iterations: usize,
    /// Minimum parallax (degrees) between the host ray and the best observer ray.
    pub min_parallax_deg: f64,
}

impl Default for TriangulationParams {
    /// 2 px, 8 iterations, 1° parallax, and the depth range of a scene with median depth 1
    /// (`[0.02, 50]`, the scale DPVO initialises with).
    fn default() -> Self {
        Self::for_median_depth(1.0)
    }
}

impl TriangulationParams {
    /// Defaults with the depth range `[NEAR_DEPTH_FACTOR·m, FAR_DEPTH_FACTOR·m]` for a host
    /// keyframe whose median scene depth is `m` (trajectory units).
    pub fn for_median_depth(median_depth: f64) -> Self {
        Self {
            max_reprojection_px: 2.0,
            min_depth: NEAR_DEPTH_FACTOR * median_depth,
            max_depth: FAR_DEPTH_FACTOR * median_depth,
            iterations: 8,
            min_parallax_deg: 1.0,
        }
    }
}

/// An accepted point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangulatedPoint {
    /// The point in the host camera frame (trajectory units); `p_host.z = 1 / inv_depth`.
    pub p_host: Vector3<f64>,
    /// The point in the world frame: `world_from_host · p_host`.
    pub p_world: Vector3<f64>,
    /// The refined inverse depth `ρ` of the host ray (1 / trajectory units).
    pub inv_depth: f64,
    /// Largest observer reprojection error at the solution (px).
    pub max_reprojection_px: f64,
    /// Largest angle at the point between the host ray and an observer ray (degrees).
    pub parallax_deg: f64,
    /// Levenberg–Marquardt linearisations used.
    pub iterations: usize,
}

/// Why a keypoint was not lifted to 3-D. Variants carry the offending value.
#[derive(Clone, Copy, Debug, Error, PartialEq)]
pub enum TriangulationReject {
    /// Largest observer reprojection error (px) `≥ max_reprojection_px`.
    #[error("reprojection error {0:.3} px is too large")]
    Reprojection(f64),
    /// Host depth `1/ρ` (trajectory units; negative or infinite when the linear solution lies
    /// behind the host or at infinity) outside `[min_depth, max_depth]`.
    #[error("host depth {0} outside the accepted range")]
    Depth(f64),
    /// The point lies behind observer `observer` (its depth there, trajectory units, is `≤ 0`).
    #[error("point behind observer {observer} (depth {depth})")]
    BehindObserver {
        /// Index of the observer in the input.
        observer: usize,
        /// Depth in that observer (trajectory units).
        depth: f64,
    },
    /// Largest parallax (degrees) `< min_parallax_deg`: the depth is unobservable.
    #[error("parallax {0:.3} deg is too small")]
    Parallax(f64),
    /// No observers, non-finite input, or a singular problem.
    #[error("degenerate triangulation input")]
    Degenerate,
    /// [`triangulate_many`]: a track names an observer index that does not exist.
    #[error("observer index {index} out of range ({observers} observers)")]
    UnknownObserver {
        /// The index named by the track.
        index: usize,
        /// Number of observers given.
        observers: usize,
    },
}

/// Residual and its derivative for one observer: `r(ρ) = π(R·b + ρ·t) − uv_obs` (px) and
/// `∂r/∂ρ = ∂π/∂q · t` (px per unit of inverse depth), with `(R, t) = obs_from_host` and
/// `host_bearing = b = K⁻¹[u, v, 1]ᵀ`. `None` if the point is not in front of the observer
/// (`q_z ≤ 0`; for `ρ > 0` the observer depth is `q_z / ρ`).
pub fn inverse_depth_residual(
    k: &Pinhole,
    obs_from_host: &SE3,
    host_bearing: &Vector3<f64>,
    inv_depth: f64,
    obs_uv: &Vector2<f64>,
) -> Option<(Vector2<f64>, Vector2<f64>)> {
    let r = obs_from_host.rotation_matrix();
    residual(
        k,
        &r,
        &obs_from_host.translation,
        host_bearing,
        inv_depth,
        obs_uv,
    )
}

fn residual(
    k: &Pinhole,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    b: &Vector3<f64>,
    rho: f64,
    uv: &Vector2<f64>,
) -> Option<(Vector2<f64>, Vector2<f64>)> {
    let q = r * b + t * rho;
    if !positive(q.z) {
        return None;
    }
    let proj = Vector2::new(k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
    Some((proj - uv, k.project_jacobian(&q) * t))
}

/// One observer, expressed relative to the host.
struct Observer {
    /// Rotation of `obs_from_host`.
    r: Matrix3<f64>,
    /// Translation of `obs_from_host` (the host centre in the observer frame).
    t: Vector3<f64>,
    /// Observer centre in the host frame: `−Rᵀ·t`.
    centre_in_host: Vector3<f64>,
    /// Observed pixel.
    uv: Vector2<f64>,
}

fn relative(world_from_host: &SE3, world_from_obs: &SE3) -> (Matrix3<f64>, Vector3<f64>) {
    let obs_from_host = world_from_obs.inverse().compose(world_from_host);
    (obs_from_host.rotation_matrix(), obs_from_host.translation)
}

fn observer(rt: &(Matrix3<f64>, Vector3<f64>), uv: Vector2<f64>) -> Observer {
    let (r, t) = *rt;
    Observer {
        r,
        t,
        centre_in_host: -(r.transpose() * t),
        uv,
    }
}

/// `x > 0`, false for NaN (so rejections catch non-finite values).
fn positive(x: f64) -> bool {
    x > 0.0
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b)).to_degrees()
}

/// Cost `½ Σ ‖r_j‖²`, `H = Σ ‖J_j‖²`, `g = Σ J_jᵀ r_j`; `None` if behind an observer.
fn normal_equations(k: &Pinhole, obs: &[Observer], b: &Vector3<f64>, rho: f64) -> Option<[f64; 3]> {
    let mut acc = [0.0; 3];
    for o in obs {
        let (res, jac) = residual(k, &o.r, &o.t, b, rho, &o.uv)?;
        acc[0] += 0.5 * res.norm_squared();
        acc[1] += jac.norm_squared();
        acc[2] += jac.dot(&res);
    }
    Some(acc)
}

/// Lifts the host keypoint `host_uv` of the camera `world_from_host` to 3-D from its pixels in
/// observer cameras (`(world_from_obs, uv_obs)`), all poses fixed, optimising only the inverse
/// depth of the host ray (see the module docs for the model, the method and the checks).
///
/// `init_inv_depth` (1 / trajectory units), if given, positive and in front of every observer,
/// replaces the linear initialisation.
pub fn triangulate_hosted(
    k: &Pinhole,
    world_from_host: &SE3,
    host_uv: &Vector2<f64>,
    observations: &[(SE3, Vector2<f64>)],
    init_inv_depth: Option<f64>,
    params: &TriangulationParams,
) -> Result<TriangulatedPoint, TriangulationReject> {
    let obs: Vec<Observer> = observations
        .iter()
        .map(|(world_from_obs, uv)| observer(&relative(world_from_host, world_from_obs), *uv))
        .collect();
    solve(k, world_from_host, host_uv, &obs, init_inv_depth, params)
}

fn solve(
    k: &Pinhole,
    world_from_host: &SE3,
    host_uv: &Vector2<f64>,
    obs: &[Observer],
    init_inv_depth: Option<f64>,
    params: &TriangulationParams,
) -> Result<TriangulatedPoint, TriangulationReject> {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if obs.is_empty()
        || !finite(host_uv.as_slice())
        || obs
            .iter()
            .any(|o| !finite(o.uv.as_slice()) || !finite(o.t.as_slice()))
    {
        return Err(TriangulationReject::Degenerate);
    }
    let b = k.bearing(host_uv);

    // 1. Ray parallax from the measurements.
    let ray_parallax = obs
        .iter()
        .map(|o| angle_deg(&b, &(o.r.transpose() * k.bearing(&o.uv))))
        .fold(0.0, f64::max);
    if ray_parallax < params.min_parallax_deg {
        return Err(TriangulationReject::Parallax(ray_parallax));
    }

    // 2. Initial inverse depth: the caller's if usable, else the one-unknown DLT.
    let feasible = |rho: f64| rho > 0.0 && normal_equations(k, obs, &b, rho).is_some();
    let rho0 = match init_inv_depth {
        Some(rho) if rho.is_finite() && feasible(rho) => rho,
        _ => {
            let (mut num, mut den) = (0.0, 0.0);
            for o in obs {
                let f = k.bearing(&o.uv).normalize();
                let a = f.cross(&(o.r * b));
                let c = f.cross(&o.t);
                num += a.dot(&c);
                den += c.norm_squared();
            }
            if !positive(den) {
                return Err(TriangulationReject::Degenerate);
            }
            let rho = -num / den;
            if !positive(rho) {
                return Err(TriangulationReject::Depth(1.0 / rho));
            }
            rho
        }
    };
    if let Some((j, o)) = obs
        .iter()
        .enumerate()
        .find(|(_, o)| (o.r * b + o.t * rho0).z <= 0.0)
    {
        return Err(TriangulationReject::BehindObserver {
            observer: j,
            depth: (o.r * b + o.t * rho0).z / rho0,
        });
    }

    // 3. Levenberg–Marquardt on the scalar ρ.
    let mut rho = rho0;
    let Some([mut cost, mut h, mut g]) = normal_equations(k, obs, &b, rho) else {
        return Err(TriangulationReject::Degenerate);
    };
    let mut lambda = 1e-3;
    let mut used = 0;
    while used < params.iterations {
        if !positive(h) {
            break;
        }
        let step = -g / (h * (1.0 + lambda));
        // Converged: the step is at the rounding level of ρ.
        if !positive(step.abs() - 1e-13 * rho) {
            break;
        }
        used += 1;
        let mut cand = rho + step;
        if !positive(cand) {
            cand = 0.1 * rho;
        }
        match normal_equations(k, obs, &b, cand) {
            Some([c, hc, gc]) if c <= cost => {
                (rho, cost, h, g) = (cand, c, hc, gc);
                lambda = (lambda * 0.1).max(1e-12);
            }
            _ => lambda *= 10.0,
        }
    }
    if !positive(h) || !rho.is_finite() {
        return Err(TriangulationReject::Degenerate);
    }

    // 4. Checks.
    let depth = 1.0 / rho;
    if !(params.min_depth..=params.max_depth).contains(&depth) {
        return Err(TriangulationReject::Depth(depth));
    }
    let p_host = b * depth;
    let mut max_err: f64 = 0.0;
    let mut parallax: f64 = 0.0;
    for (j, o) in obs.iter().enumerate() {
        let p_obs = o.r * p_host + o.t;
        if !positive(p_obs.z) {
            return Err(TriangulationReject::BehindObserver {
                observer: j,
                depth: p_obs.z,
            });
        }
        let Some(uv) = k.project(&p_obs) else {
            return Err(TriangulationReject::Degenerate);
        };
        max_err = max_err.max((uv - o.uv).norm());
        parallax = parallax.max(angle_deg(&p_host, &(p_host - o.centre_in_host)));
    }
    if !positive(params.max_reprojection_px - max_err) {
        return Err(TriangulationReject::Reprojection(max_err));
    }
    if parallax < params.min_parallax_deg {
        return Err(TriangulationReject::Parallax(parallax));
    }
    Ok(TriangulatedPoint {
        p_host,
        p_world: world_from_host.act(&p_host),
        inv_depth: rho,
        max_reprojection_px: max_err,
        parallax_deg: parallax,
        iterations: used,
    })
}

/// One host keypoint for [`triangulate_many`].
#[derive(Clone, Debug, PartialEq)]
pub struct HostedTrack {
    /// Pixel in the host keyframe.
    pub host_uv: Vector2<f64>,
    /// `(observer index into world_from_observers, pixel in that observer)`.
    pub observations: Vec<(usize, Vector2<f64>)>,
    /// Optional initial inverse depth (1 / trajectory units), e.g. the odometry's patch depth.
    pub init_inv_depth: Option<f64>,
}

/// [`triangulate_hosted`] for every track of one host keyframe, the observer poses
/// (`world_from_camera`, e.g. keyframes `i−1` and `i+1`) shared by all tracks and their
/// relative poses computed once. Returns one result per track, in order.
pub fn triangulate_many(
    k: &Pinhole,
    world_from_host: &SE3,
    world_from_observers: &[SE3],
    tracks: &[HostedTrack],
    params: &TriangulationParams,
) -> Vec<Result<TriangulatedPoint, TriangulationReject>> {
    let rel: Vec<_> = world_from_observers
        .iter()
        .map(|w| relative(world_from_host, w))
        .collect();
    tracks
        .iter()
        .map(|track| {
            let obs = track
                .observations
                .iter()
                .map(|&(index, uv)| {
                    rel.get(index).map(|rt| observer(rt, uv)).ok_or(
                        TriangulationReject::UnknownObserver {
                            index,
                            observers: rel.len(),
                        },
                    )
                })
                .collect::<Result<Vec<_>, _>>()?;
            solve(
                k,
                world_from_host,
                &track.host_uv,
                &obs,
                track.init_inv_depth,
                params,
            )
        })
        .collect()
}
