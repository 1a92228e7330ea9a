//! Refinement of a loop's Sim(3) by its reprojection error in both images (as ORB-SLAM's
//! `Optimizer::OptimizeSim3`), after RANSAC-Umeyama has found it from 3-D–3-D pairs.
//!
//! **Why.** Umeyama minimises `Σ‖P_t − (s·R·P_s + t)‖²`, so an error in a point's depth moves
//! the fit as much as an error across the ray. Points triangulated from a small baseline (a
//! mostly rotating camera) are wrong mainly in depth, and their clouds are distorted: the fitted
//! rotation can then be 10–30° off although every 2-D match is right. The pixels are what the
//! cameras measured; depth enters a reprojection only through the translation's parallax.
//!
//! **Problem.** With `S = target_from_source = (s, R, t)`, pairs `k` of camera-frame points
//! `P_s,k`, `P_t,k` and their (undistorted) keypoints `u_s,k`, `u_t,k`:
//!
//! `min_S Σ_k ρ(‖π_t(S·P_s,k) − u_t,k‖) + ρ(‖π_s(S⁻¹·P_t,k) − u_s,k‖) + (Δσ / σ_prior)²`
//!
//! with `ρ` Huber on the pixel distance (`huber_px`), `π` the pinhole projection, and a prior on
//! the change of log-scale `Δσ` from the initial model: under a pure rotation the reprojections do
//! not see the scale at all, which the 3-D fit measured.
//!
//! **Solver.** Levenberg–Marquardt on the left perturbation `S ← exp(δ)·S`, `δ = [ρ, ω, σ]`
//! ([`Sim3::exp`]), with the analytic Jacobians
//! `∂(exp(δ)·x)/∂δ|₀ = [I, −[x]ₓ, x]` and, for the inverse, `∂(S⁻¹·exp(−δ)·x)/∂δ|₀ =
//! −(Rᵀ/s)·[I, −[x]ₓ, x]`. Rounds alternate optimisation on the current inliers with a recount
//! over all pairs: an inlier reprojects within `inlier_px` in *both* images, in front of both
//! cameras. The first round starts from the caller's inliers (RANSAC's).

use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};

use crate::error::GeometryError;
use crate::pose_graph::RobustKernel;
use crate::sim3::{Matrix7, Sim3, Vector7};
use crate::so3::hat;
use crate::triangulate::Pinhole;

/// One correspondence: camera-frame points and their keypoints in pixels (undistorted).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairObservation {
    /// The point in the source camera's frame.
    pub p_source: Vector3<f64>,
    /// Its keypoint in the source image (px).
    pub uv_source: Vector2<f64>,
    /// The point in the target camera's frame.
    pub p_target: Vector3<f64>,
    /// Its keypoint in the target image (px).
    pub uv_target: Vector2<f64>,
}

/// Settings of [`refine_sim3`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineParams {
    /// Huber threshold on each image's pixel error.
    pub huber_px: f64,
    /// Inlier test: the pixel error in both images is below this.
    pub inlier_px: f64,
    /// Standard deviation of the log-scale change allowed from the initial model.
    pub scale_prior: f64,
    /// Optimise / recount rounds.
    pub rounds: usize,
    /// Levenberg–Marquardt iterations per round.
    pub iterations: usize,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            huber_px: 2.0,
            inlier_px: 4.0,
            scale_prior: 0.1,
            rounds: 3,
            iterations: 10,
        }
    }
}

/// Result of [`refine_sim3`].
#[derive(Clone, Debug, PartialEq)]
pub struct Refined {
    /// The refined `target_from_source`.
    pub model: Sim3,
    /// Inlier flag per pair (both reprojections within `inlier_px`).
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub num_inliers: usize,
    /// RMS pixel error of the inliers over both images.
    pub rms_px: f64,
}

/// `[I, −[x]ₓ, x]`: the derivative of `exp(δ)·x` at `δ = 0`.
pub(crate) fn point_jacobian(x: &Vector3<f64>) -> SMatrix<f64, 3, 7> {
    let mut j = SMatrix::<f64, 3, 7>::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-hat(x)));
    j.fixed_view_mut::<3, 1>(0, 6).copy_from(x);
    j
}

/// The two pixel residuals of a pair under `s` (source→target and target→source).
fn residuals(
    s: &Sim3,
    inv: &Sim3,
    o: &PairObservation,
    cs: &Pinhole,
    ct: &Pinhole,
) -> Option<(Vector2<f64>, Vector2<f64>)> {
    let a = ct.project(&s.act(&o.p_source))? - o.uv_target;
    let b = cs.project(&inv.act(&o.p_target))? - o.uv_source;
    Some((a, b))
}

/// Residuals and their 2×7 Jacobians with respect to the left perturbation of `s`.
#[allow(clippy::type_complexity)]
fn linearise(
    s: &Sim3,
    inv: &Sim3,
    o: &PairObservation,
    cs: &Pinhole,
    ct: &Pinhole,
) -> Option<[(Vector2<f64>, SMatrix<f64, 2, 7>); 2]> {
    let q = s.act(&o.p_source);
    let y = inv.act(&o.p_target);
    let ra = ct.project(&q)? - o.uv_target;
    let rb = cs.project(&y)? - o.uv_source;
    let ja: SMatrix<f64, 2, 7> = ct.project_jacobian(&q) * point_jacobian(&q);
    let a: Matrix3<f64> = inv.rotation.to_rotation_matrix().into_inner() * inv.scale;
    let jb: SMatrix<f64, 2, 7> = cs.project_jacobian(&y) * (-a) * point_jacobian(&o.p_target);
    Some([(ra, ja), (rb, jb)])
}

/// `ρ` of one pixel error `r`: `½r²` inside the threshold, `δ(|r| − ½δ)` outside (half the
/// pose graph's Huber `ρ(r²)`, so gradients are `weight · r`).
fn huber_cost(kernel: &RobustKernel, norm: f64) -> f64 {
    0.5 * kernel.rho(norm * norm)
}

struct Problem<'a> {
    pairs: &'a [PairObservation],
    /// Huber at `huber_px` on each image's pixel error.
    huber: RobustKernel,
    cs: &'a Pinhole,
    ct: &'a Pinhole,
    p: &'a RefineParams,
    sigma0: f64,
}

impl Problem<'_> {
    /// Robust cost over the active pairs; a pair behind a camera costs as a Huber error of
    /// 100 × the threshold (so a step cannot hide points behind the camera).
    fn cost(&self, s: &Sim3, active: &[bool]) -> f64 {
        let inv = s.inverse();
        let behind = huber_cost(&self.huber, 100.0 * self.p.huber_px);
        let mut c = 0.0;
        for (o, _) in self.pairs.iter().zip(active).filter(|(_, a)| **a) {
            match residuals(s, &inv, o, self.cs, self.ct) {
                Some((a, b)) => {
                    c += huber_cost(&self.huber, a.norm()) + huber_cost(&self.huber, b.norm())
                }
                None => c += 2.0 * behind,
            }
        }
        let ds = (s.scale.ln() - self.sigma0) / self.p.scale_prior;
        c + 0.5 * ds * ds
    }

    /// One Levenberg–Marquardt run from `s` on the active pairs.
    fn optimise(&self, mut s: Sim3, active: &[bool]) -> Sim3 {
        let mut cost = self.cost(&s, active);
        let mut lambda = 1e-3;
        for _ in 0..self.p.iterations {
            let inv = s.inverse();
            let mut h = Matrix7::zeros();
            let mut g = Vector7::zeros();
            for (o, _) in self.pairs.iter().zip(active).filter(|(_, a)| **a) {
                let Some(lin) = linearise(&s, &inv, o, self.cs, self.ct) else {
                    continue;
                };
                for (r, j) in lin {
                    let w = self.huber.weight(r.norm_squared());
                    h += j.transpose() * j * w;
                    g += j.transpose() * r * w;
                }
            }
            // Scale prior: residual (σ − σ₀)/σ_p, Jacobian 1/σ_p on δσ.
            let ip = 1.0 / self.p.scale_prior;
            h[(6, 6)] += ip * ip;
            g[6] += ip * ip * (s.scale.ln() - self.sigma0);
            let mut improved = false;
            for _ in 0..8 {
                let mut a = h;
                for k in 0..7 {
                    a[(k, k)] += lambda * (h[(k, k)] + 1e-9);
                }
                let Some(step) = a.cholesky().map(|c| c.solve(&(-g))) else {
                    lambda *= 10.0;
                    continue;
                };
                let cand = Sim3::exp(&step).compose(&s);
                let c = self.cost(&cand, active);
                if c < cost {
                    s = cand;
                    improved = (cost - c) > 1e-10 * cost.max(1e-300);
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-9);
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        s
    }

    /// Inliers of `s` over all pairs, and the RMS pixel error over them.
    fn inliers(&self, s: &Sim3) -> (Vec<bool>, usize, f64) {
        let inv = s.inverse();
        let (mut n, mut sq) = (0usize, 0.0);
        let mask = self
            .pairs
            .iter()
            .map(|o| match residuals(s, &inv, o, self.cs, self.ct) {
                Some((a, b)) if a.norm() < self.p.inlier_px && b.norm() < self.p.inlier_px => {
                    n += 1;
                    sq += a.norm_squared() + b.norm_squared();
                    true
                }
                _ => false,
            })
            .collect();
        let rms = if n > 0 {
            (sq / (2 * n) as f64).sqrt()
        } else {
            f64::NAN
        };
        (mask, n, rms)
    }
}

/// The checks both refinements make: one inlier flag per observation, and Huber threshold,
/// inlier threshold and scale prior finite and > 0.
pub(crate) fn check_inputs(
    observations: usize,
    flags: usize,
    [huber_px, inlier_px, scale_prior]: [f64; 3],
) -> Result<(), GeometryError> {
    if flags != observations {
        return Err(GeometryError::LengthMismatch {
            source_len: observations,
            target_len: flags,
        });
    }
    for (name, v) in [
        ("huber_px", huber_px),
        ("inlier_px", inlier_px),
        ("scale_prior", scale_prior),
    ] {
        if !(v > 0.0 && v.is_finite()) {
            return Err(GeometryError::InvalidParameter {
                name,
                reason: format!("{v} must be finite and > 0"),
            });
        }
    }
    Ok(())
}

/// Refines `initial` (`target_from_source`) on `pairs` (see the module docs). `initial_inliers`
/// selects the pairs of the first round (RANSAC's inliers); it must have one flag per pair.
///
/// # Errors
/// Mismatched lengths or invalid parameters.
pub fn refine_sim3(
    pairs: &[PairObservation],
    source_camera: &Pinhole,
    target_camera: &Pinhole,
    initial: &Sim3,
    initial_inliers: &[bool],
    params: &RefineParams,
) -> Result<Refined, GeometryError> {
    check_inputs(
        pairs.len(),
        initial_inliers.len(),
        [params.huber_px, params.inlier_px, params.scale_prior],
    )?;
    let problem = Problem {
        pairs,
        huber: RobustKernel::Huber {
            scale: params.huber_px,
        },
        cs: source_camera,
        ct: target_camera,
        p: params,
        sigma0: initial.scale.ln(),
    };
    let mut model = *initial;
    let mut active = initial_inliers.to_vec();
    let (mut mask, mut count, mut rms) = problem.inliers(&model);
    for _ in 0..params.rounds.max(1) {
        if active.iter().filter(|a| **a).count() < 3 {
            break;
        }
        model = problem.optimise(model, &active);
        (mask, count, rms) = problem.inliers(&model);
        if mask == active {
            break;
        }
        active.clone_from(&mask);
    }
    Ok(Refined {
        model,
        inliers: mask,
        num_inliers: count,
        rms_px: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn truth() -> Sim3 {
        Sim3::from_parts(
            UnitQuaternion::from_euler_angles(0.05, -0.2, 0.12),
            Vector3::new(0.03, -0.02, 0.01),
            1.3,
        )
    }

    /// A scene seen by both cameras, target_from_source = `truth()`: exact keypoints, and
    /// camera-frame points whose depths are scaled by independent factors in
    /// `[1 − depth_noise, 1 + depth_noise]` along their rays (triangulation's error).
    fn scene(n: usize, depth_noise: f64, seed: u64) -> Vec<PairObservation> {
        let (c, s) = (Pinhole::tum_fr1(), truth());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        while out.len() < n {
            let uv = Vector2::new(rng.random_range(40.0..600.0), rng.random_range(40.0..440.0));
            let z = rng.random_range(0.8..3.0);
            let p_source = c.unproject(&uv, 1.0 / z);
            let p_target = s.act(&p_source);
            let Some(uv_t) = c.project(&p_target) else {
                continue;
            };
            if !(0.0..640.0).contains(&uv_t.x) || !(0.0..480.0).contains(&uv_t.y) {
                continue;
            }
            let f = |rng: &mut ChaCha8Rng| 1.0 + rng.random_range(-depth_noise..=depth_noise);
            out.push(PairObservation {
                p_source: p_source * f(&mut rng),
                uv_source: uv,
                p_target: p_target * f(&mut rng),
                uv_target: uv_t,
            });
        }
        out
    }

    fn rotation_error_deg(a: &Sim3, b: &Sim3) -> f64 {
        a.rotation.angle_to(&b.rotation).to_degrees()
    }

    /// The analytic Jacobians against central differences of the residuals.
    #[test]
    fn jacobians_match_finite_differences() {
        let (c, s) = (Pinhole::tum_fr1(), truth());
        let o = scene(1, 0.3, 3)[0];
        let inv = s.inverse();
        let lin = linearise(&s, &inv, &o, &c, &c).unwrap();
        let h = 1e-6;
        for k in 0..7 {
            let mut d = Vector7::zeros();
            d[k] = h;
            let (sp, sm) = (Sim3::exp(&d).compose(&s), Sim3::exp(&(-d)).compose(&s));
            let (ap, bp) = residuals(&sp, &sp.inverse(), &o, &c, &c).unwrap();
            let (am, bm) = residuals(&sm, &sm.inverse(), &o, &c, &c).unwrap();
            for (num, an) in [
                ((ap - am) / (2.0 * h), lin[0].1),
                ((bp - bm) / (2.0 * h), lin[1].1),
            ] {
                for r in 0..2 {
                    let (x, y) = (num[r], an[(r, k)]);
                    assert!(
                        (x - y).abs() < 1e-4 * (1.0 + y.abs()),
                        "d/dδ{k} row {r}: {x} vs {y}"
                    );
                }
            }
        }
    }

    /// With depths wrong by up to ±40 % but exact pixels, Umeyama's rotation is off by degrees;
    /// the refinement brings it within a few tenths of a degree (the depth error still acts
    /// through the translation's parallax), and keeps at least 90 % of the pairs as inliers (4 px).
    #[test]
    fn refinement_recovers_the_rotation_that_depth_error_spoils() {
        let pairs = scene(120, 0.4, 7);
        let src: Vec<_> = pairs.iter().map(|o| o.p_source).collect();
        let dst: Vec<_> = pairs.iter().map(|o| o.p_target).collect();
        let fit = crate::umeyama(&src, &dst, true).unwrap();
        let before = rotation_error_deg(&fit, &truth());
        let c = Pinhole::tum_fr1();
        let r = refine_sim3(
            &pairs,
            &c,
            &c,
            &fit,
            &vec![true; pairs.len()],
            &RefineParams::default(),
        )
        .unwrap();
        let after = rotation_error_deg(&r.model, &truth());
        assert!(before > 1.0, "the test needs a spoiled start: {before}°");
        assert!(
            after < 0.5 && after < before / 5.0,
            "rotation error {before}° → {after}°"
        );
        assert!(
            r.num_inliers * 10 >= pairs.len() * 9,
            "{} inliers",
            r.num_inliers
        );
        assert!(r.rms_px < 2.0, "rms {}", r.rms_px);
    }

    /// Gross mismatches are not inliers, and they do not pull the model.
    #[test]
    fn mismatches_are_recounted_as_outliers() {
        let mut pairs = scene(100, 0.2, 11);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for o in pairs.iter_mut().take(30) {
            o.uv_target = Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0));
        }
        let c = Pinhole::tum_fr1();
        let start = Sim3::exp(&Vector7::from_column_slice(&[
            0.01, 0.0, -0.01, 0.02, -0.03, 0.01, 0.05,
        ]))
        .compose(&truth());
        let r = refine_sim3(
            &pairs,
            &c,
            &c,
            &start,
            &vec![true; pairs.len()],
            &RefineParams::default(),
        )
        .unwrap();
        assert!(rotation_error_deg(&r.model, &truth()) < 0.2);
        assert!(r.inliers[30..].iter().all(|&b| b));
        let wrong_kept = r.inliers[..30].iter().filter(|&&b| b).count();
        assert!(wrong_kept <= 1, "{wrong_kept} mismatches kept");
    }

    #[test]
    fn bad_input_is_refused() {
        let pairs = scene(5, 0.0, 1);
        let c = Pinhole::tum_fr1();
        assert!(
            refine_sim3(
                &pairs,
                &c,
                &c,
                &truth(),
                &[true; 4],
                &RefineParams::default()
            )
            .is_err()
        );
        let p = RefineParams {
            inlier_px: f64::NAN,
            ..RefineParams::default()
        };
        assert!(refine_sim3(&pairs, &c, &c, &truth(), &[true; 5], &p).is_err());
    }
}
