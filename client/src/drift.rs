//! Seeded synthetic odometry drift, to corrupt a ground-truth trajectory by a known amount.
//!
//! The loop-closure server's effect is measured apart from odometry errors by streaming ground-truth
//! poses corrupted by this model instead of poses from the odometry. The error grows along the
//! path, as monocular VO drift does: in rotation, translation and scale.
//!
//! # Model
//! Poses are `world_from_camera` (`T_k`, maps camera-`k` coordinates to the world). For each step
//! the relative motion `D_k = T_{k-1}⁻¹ T_k = (R_k, t_k)` (camera `k` in camera `k-1`'s frame) has
//! length `d_k = |t_k|` (metres) and rotation angle `φ_k = |Log(R_k)|` (radians). The drifted
//! motion is
//!
//! ```text
//! R'_k = R_k · Exp(θ_k a_k)              θ_k = rad(rot_deg_per_rad · φ_k + rot_deg_per_m · d_k)
//! t'_k = s_k · (t_k + trans_frac · d_k · b_k)
//! s_k  = exp(λ_k),  λ_k = ± scale_per_m · Σ_{j≤k} d_j
//! ```
//!
//! (a right perturbation of the rotation, in camera `k-1`'s frame), chained from the first pose:
//! `T'_0 = T_0`, `T'_k = T'_{k-1} D'_k`. So `T'_{k-1}⁻¹ T'_k = D'_k` exactly: every step's rotation
//! error has angle `θ_k`, its translation error (before scale) has length `trans_frac · d_k`, and
//! the log-scale drifts by `scale_per_m` per metre, with a sign drawn from the seed (a steady
//! shrink or growth, as monocular scale drift is over a short sequence).
//!
//! The error directions `a_k`, `b_k` (unit vectors in camera `k-1`'s frame) are independent
//! Brownian motions on the unit sphere, started uniformly at random, whose clock is the travel
//! `u_k = d_k / 1 m + φ_k / 1 rad`: their correlation decays as `E[a_0 · a_k] = exp(-U_k / L)`,
//! with `U_k = Σ u_j` and `L =` [`DIRECTION_CORRELATION_TRAVEL`]. Over less travel than `L` the
//! errors add up coherently (end-point error ≈ rate · distance, like a biased VO); over much more
//! they add up as a random walk. No motion means no error and no change of direction.
//!
//! Everything is drawn from one ChaCha8 stream seeded with `seed`, and the draws do not depend on
//! the rates: the same seed gives the same output, and changing a rate only rescales its error.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Travel (metres plus radians) over which an error direction decorrelates to `1/e`.
pub const DIRECTION_CORRELATION_TRAVEL: f64 = 5.0;

/// A seeded drift model; see the module documentation for the equations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftModel {
    /// Seed of the random error directions and the scale drift's sign.
    pub seed: u64,
    /// Rotation error per metre travelled, degrees per metre.
    pub rot_deg_per_m: f64,
    /// Rotation error per radian of rotation travelled, degrees per radian.
    pub rot_deg_per_rad: f64,
    /// Translation error as a fraction of the distance travelled (dimensionless).
    pub trans_frac: f64,
    /// Log-scale drift per metre travelled, 1/metre (`0.05` → ×e^{±0.05} after 1 m).
    pub scale_per_m: f64,
}

impl DriftModel {
    /// Defaults of the CLI flags, with this seed.
    pub fn with_seed(seed: u64) -> Self {
        Self {
            seed,
            rot_deg_per_m: 1.0,
            rot_deg_per_rad: 2.0,
            trans_frac: 0.03,
            scale_per_m: 0.05,
        }
    }

    /// The drifted trajectory `T'_k` of `world_from_camera` (in sequence order): same length,
    /// `T'_0 = T_0`, each relative motion perturbed as the module documentation states.
    pub fn apply(&self, world_from_camera: &[Isometry3<f64>]) -> Vec<Isometry3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut rot_axis = SphereWalk::new(&mut rng);
        let mut trans_dir = SphereWalk::new(&mut rng);
        let scale_sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let mut log_scale = 0.0;

        let mut out = Vec::with_capacity(world_from_camera.len());
        let Some(first) = world_from_camera.first() else {
            return out;
        };
        out.push(*first);
        let mut prev_drifted = *first;
        for w in world_from_camera.windows(2) {
            let cam_prev_from_cam = w[0].inv_mul(&w[1]);
            let t = cam_prev_from_cam.translation.vector;
            let dist_m = t.norm();
            let angle_rad = cam_prev_from_cam.rotation.angle();
            let travel = dist_m + angle_rad;
            let a = rot_axis.step(&mut rng, travel);
            let b = trans_dir.step(&mut rng, travel);

            let theta_rad =
                (self.rot_deg_per_rad * angle_rad + self.rot_deg_per_m * dist_m).to_radians();
            log_scale += scale_sign * self.scale_per_m * dist_m;
            let rotation =
                cam_prev_from_cam.rotation * UnitQuaternion::from_scaled_axis(a * theta_rad);
            let translation = log_scale.exp() * (t + b * (self.trans_frac * dist_m));
            let drifted_step = Isometry3::from_parts(Translation3::from(translation), rotation);

            prev_drifted *= drifted_step;
            out.push(prev_drifted);
        }
        out
    }
}

/// A Brownian motion on the unit sphere: each step moves the direction along a geodesic by the
/// tangent part of `N(0, σ² u I₃)`, `σ² = 1 / DIRECTION_CORRELATION_TRAVEL`, for travel `u`.
#[derive(Debug, Clone, Copy)]
struct SphereWalk {
    dir: Vector3<f64>,
}

impl SphereWalk {
    /// Starts at a direction uniform on the sphere.
    fn new(rng: &mut ChaCha8Rng) -> Self {
        let g = gaussian3(rng);
        let n = g.norm();
        let dir = if n > 0.0 { g / n } else { Vector3::x() };
        Self { dir }
    }

    /// Moves by `travel` (≥ 0) and returns the new direction. Always draws three normals.
    fn step(&mut self, rng: &mut ChaCha8Rng, travel: f64) -> Vector3<f64> {
        let e = gaussian3(rng) * (travel / DIRECTION_CORRELATION_TRAVEL).sqrt();
        let tangent = e - self.dir * self.dir.dot(&e);
        let angle = tangent.norm();
        if angle > 0.0 {
            let moved = self.dir * angle.cos() + tangent * (angle.sin() / angle);
            self.dir = moved.normalize();
        }
        self.dir
    }
}

/// Three independent standard normals (Box–Muller).
fn gaussian3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    let mut normal = || {
        let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]: ln is finite
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    Vector3::new(normal(), normal(), normal())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zero(seed: u64) -> DriftModel {
        DriftModel {
            seed,
            rot_deg_per_m: 0.0,
            rot_deg_per_rad: 0.0,
            trans_frac: 0.0,
            scale_per_m: 0.0,
        }
    }

    /// A wavy path with rotation and translation in every step: `n` steps of about `step_m`.
    fn wavy_path(n: usize, step_m: f64) -> Vec<Isometry3<f64>> {
        (0..n)
            .map(|k| {
                let s = k as f64;
                let p = Vector3::new(s * step_m, (s * 0.01).sin(), 0.3 * (s * 0.007).cos());
                let q = UnitQuaternion::from_euler_angles(0.3 * (s * 0.02).sin(), 0.002 * s, 0.1);
                Isometry3::from_parts(Translation3::from(p), q)
            })
            .collect()
    }

    fn straight_path(n: usize, step_m: f64) -> Vec<Isometry3<f64>> {
        (0..n)
            .map(|k| Isometry3::translation(k as f64 * step_m, 0.0, 0.0))
            .collect()
    }

    fn step(traj: &[Isometry3<f64>], k: usize) -> Isometry3<f64> {
        traj[k - 1].inv_mul(&traj[k])
    }

    #[test]
    fn zero_drift_reproduces_the_input() {
        let gt = wavy_path(2000, 0.01);
        let out = zero(5).apply(&gt);
        assert_eq!(out.len(), gt.len());
        assert_eq!(out[0], gt[0]);
        for (o, g) in out.iter().zip(&gt) {
            // Re-chaining T_{k-1} (T_{k-1}⁻¹ T_k) only adds rounding.
            assert!((o.translation.vector - g.translation.vector).norm() < 1e-9);
            assert!(o.rotation.angle_to(&g.rotation) < 1e-9);
        }
        assert!(zero(1).apply(&[]).is_empty());
    }

    #[test]
    fn rotation_error_per_step_has_the_modelled_angle() {
        let gt = wavy_path(3000, 0.01);
        let m = DriftModel {
            rot_deg_per_m: 1.5,
            rot_deg_per_rad: 2.0,
            ..zero(3)
        };
        let out = m.apply(&gt);
        for k in 1..gt.len() {
            let (d, dd) = (step(&gt, k), step(&out, k));
            assert!((dd.translation.vector - d.translation.vector).norm() < 1e-9);
            let want = (2.0 * d.rotation.angle() + 1.5 * d.translation.vector.norm()).to_radians();
            let got = d.rotation.angle_to(&dd.rotation);
            assert!(
                (got - want).abs() < 1e-9 + 1e-6 * want,
                "step {k}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn translation_error_matches_the_fraction_and_is_isotropic() {
        let gt = wavy_path(100_000, 0.01);
        let f = 0.03;
        let out = DriftModel {
            trans_frac: f,
            ..zero(11)
        }
        .apply(&gt);
        let (mut mean_dir, mut mean_sq, mut mean_angle) = (Vector3::zeros(), Vector3::zeros(), 0.0);
        for k in 1..gt.len() {
            let (t, tt) = (
                step(&gt, k).translation.vector,
                step(&out, k).translation.vector,
            );
            let err = tt - t;
            assert!((err.norm() - f * t.norm()).abs() < 1e-9, "step {k}");
            let b = err / (f * t.norm());
            mean_dir += b;
            mean_sq += b.component_mul(&b);
            mean_angle += t.angle(&tt);
        }
        let n = (gt.len() - 1) as f64;
        // About 1700 m + rad of travel, ~340 decorrelated directions: seeds 0..10 give |mean b| ≤ 0.1,
        // mean b_i² within 0.03 of 1/3, mean angle within 3 % of the value below.
        assert!((mean_dir / n).norm() < 0.2, "{}", mean_dir / n);
        for c in (mean_sq / n).iter() {
            assert!((c - 1.0 / 3.0).abs() < 0.06, "{}", mean_sq / n);
        }
        // Direction error of t + f d b with b uniform: E[angle] ≈ f · E[sin ψ] = f π / 4.
        let want = f * std::f64::consts::FRAC_PI_4;
        assert!(
            ((mean_angle / n) - want).abs() < 0.1 * want,
            "{}",
            mean_angle / n
        );
    }

    #[test]
    fn scale_drifts_by_the_log_rate_per_metre() {
        let gt = wavy_path(5000, 0.01);
        let r = 0.05;
        for seed in 0..8 {
            let out = DriftModel {
                scale_per_m: r,
                ..zero(seed)
            }
            .apply(&gt);
            let mut dist = 0.0;
            let mut signs = Vec::new();
            for k in 1..gt.len() {
                let (t, tt) = (
                    step(&gt, k).translation.vector,
                    step(&out, k).translation.vector,
                );
                dist += t.norm();
                let log_s = (tt.norm() / t.norm()).ln();
                assert!(
                    (log_s.abs() - r * dist).abs() < 1e-9,
                    "seed {seed} step {k}"
                );
                // Parallel: sin of the angle (acos would lose half the digits).
                assert!(t.cross(&tt).norm() < 1e-9 * t.norm() * tt.norm());
                signs.push(log_s.signum());
            }
            assert!(signs.iter().all(|s| *s == signs[0]), "one sign per seed");
        }
    }

    #[test]
    fn same_seed_same_output_other_seed_other_output() {
        let gt = wavy_path(500, 0.01);
        let a = DriftModel::with_seed(7).apply(&gt);
        assert_eq!(a, DriftModel::with_seed(7).apply(&gt));
        let b = DriftModel::with_seed(8).apply(&gt);
        assert_eq!(a[0], b[0]);
        let last = gt.len() - 1;
        assert!((a[last].translation.vector - b[last].translation.vector).norm() > 1e-4);
    }

    #[test]
    fn error_grows_along_a_straight_path() {
        // 20 m in 1 cm steps.
        let gt = straight_path(2001, 0.01);
        let err = |out: &[Isometry3<f64>], k: usize| {
            (out[k].translation.vector - gt[k].translation.vector).norm()
        };
        for seed in 0..8 {
            let out = DriftModel::with_seed(seed).apply(&gt);
            assert!(
                err(&out, 2000) > 5.0 * err(&out, 100),
                "seed {seed}: {} at 20 m, {} at 1 m",
                err(&out, 2000),
                err(&out, 100)
            );
            // Translation error alone is bounded by the triangle inequality: |Σ f d b_k| ≤ f L.
            let trans_only = DriftModel {
                trans_frac: 0.03,
                ..zero(seed)
            }
            .apply(&gt);
            for k in [100, 1000, 2000] {
                let bound = 0.03 * k as f64 * 0.01;
                assert!(err(&trans_only, k) <= bound + 1e-9);
                // Over 1 m (≪ the correlation travel) the steps add up nearly coherently.
                if k == 100 {
                    assert!(err(&trans_only, k) > 0.8 * bound);
                }
            }
        }
    }

    #[test]
    fn error_directions_decorrelate_over_the_correlation_travel() {
        // E[a_0 · a_U] = exp(-U / L) for a Brownian motion on the sphere; average over seeds.
        let (steps, u) = (500, DIRECTION_CORRELATION_TRAVEL / 500.0);
        let mut mean = 0.0;
        let seeds = 4000;
        for seed in 0..seeds {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut w = SphereWalk::new(&mut rng);
            let start = w.dir;
            for _ in 0..steps {
                w.step(&mut rng, u);
            }
            assert!((w.dir.norm() - 1.0).abs() < 1e-12);
            mean += start.dot(&w.dir);
        }
        mean /= seeds as f64;
        // Var(a_0 · a_U) ≤ 1/3 + ...: σ of the mean ≈ 0.01.
        assert!((mean - (-1.0f64).exp()).abs() < 0.04, "{mean}");
    }
}
