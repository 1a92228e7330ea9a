//! Rotation prior for a new frame (not in DPVO, whose learned update has a wide basin).
//!
//! The damped constant-velocity model ([`super::motion`]) predicts a new frame's pose by
//! continuing the last motion. When a hand-held camera reverses its pan, the prediction is off by
//! twice the inter-frame rotation (on TUM fr1_rpy up to 2 × 3.5°, ≈ 60 px at f = 517 px), beyond
//! the ±28 px that Lucas–Kanade started at pyramid level 2 can correct, and the frame's edges fail
//! or lock onto the wrong motion. Before the edges are measured, the last keyframe's patches are
//! therefore tracked into the new frame from their predicted pixels starting at the coarsest
//! pyramid level, and the rotation R that best maps the predicted bearings `p_k` onto the
//! tracked bearings `m_k` (both unit vectors in the new camera's frame) corrects the prediction:
//!
//! `R = argmin Σ ‖m_k − R·p_k‖²` (Kabsch: `H = Σ m_k p_kᵀ = U·D·Vᵀ`,
//! `R = U·diag(1, 1, det(U·Vᵀ))·Vᵀ`), refitted on the bearings whose angular residual
//! `∠(m_k, R·p_k)` is within `max(3 × median, floor)`; the corrected `camera_from_world` is
//! `[R | 0] · T_pred`, a rotation about the predicted camera centre.
//!
//! Translation is left to the bundle adjustment: over one frame it moves the image far less than
//! rotation does, and a pure rotation is what a bearing set determines without depth.

use nalgebra::{Matrix3, Vector3};

/// The fitted rotation and how many bearings support it.
#[derive(Debug, Clone, Copy)]
pub struct RotationFit {
    /// `m ≈ R·p`.
    pub rotation: Matrix3<f64>,
    pub inliers: usize,
    /// Median angular residual of the inliers (radians).
    pub median_residual: f64,
}

/// Trimmed Kabsch fit of `m_k ≈ R·p_k` over unit bearings.
///
/// `floor` (radians) is the smallest inlier threshold (the tracking noise), `rounds` the number of
/// refits. `None` with fewer than `min_inliers` bearings left or a degenerate (rank < 2)
/// cross-covariance.
pub fn fit_rotation(
    predicted: &[Vector3<f64>],
    measured: &[Vector3<f64>],
    floor: f64,
    rounds: usize,
    min_inliers: usize,
) -> Option<RotationFit> {
    assert_eq!(predicted.len(), measured.len());
    let mut inlier = vec![true; predicted.len()];
    let mut fit = None;
    for _ in 0..=rounds {
        let n = inlier.iter().filter(|&&b| b).count();
        if n < min_inliers.max(3) {
            return None;
        }
        let mut h = Matrix3::zeros();
        for ((p, m), _) in predicted
            .iter()
            .zip(measured)
            .zip(&inlier)
            .filter(|(_, b)| **b)
        {
            h += m * p.transpose();
        }
        let svd = h.svd(true, true);
        let (u, v_t) = (svd.u?, svd.v_t?);
        let s = svd.singular_values;
        // Rank < 2 (or NaN from a non-finite bearing): no rotation is determined.
        if s[1].is_nan() || s[1] <= 1e-9 * s[0].max(1e-300) {
            return None;
        }
        let d = (u * v_t).determinant().signum();
        let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
        let residuals: Vec<f64> = predicted
            .iter()
            .zip(measured)
            .map(|(p, m)| angle_between(&(r * p), m))
            .collect();
        let mut kept: Vec<f64> = residuals
            .iter()
            .zip(&inlier)
            .filter(|(_, b)| **b)
            .map(|(e, _)| *e)
            .collect();
        let mid = kept.len() / 2;
        let median = *kept.select_nth_unstable_by(mid, f64::total_cmp).1;
        fit = Some(RotationFit {
            rotation: r,
            inliers: n,
            median_residual: median,
        });
        let thresh = (3.0 * median).max(floor);
        for (b, e) in inlier.iter_mut().zip(&residuals) {
            *b = *e <= thresh;
        }
    }
    fit
}

/// Angle between two vectors (radians), stable for small angles.
fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn bearings(rng: &mut ChaCha8Rng, n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-0.6..0.6),
                    rng.random_range(-0.45..0.45),
                    1.0,
                )
                .normalize()
            })
            .collect()
    }

    /// A known rotation is recovered from noisy bearings with 30 % gross outliers, which the
    /// trimming drops; an untrimmed fit (rounds = 0) is measurably off.
    #[test]
    fn recovers_a_known_rotation_through_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let truth = Rotation3::from_scaled_axis(Vector3::new(0.01, -0.06, 0.02));
        let p = bearings(&mut rng, 96);
        let px = 1.0 / 517.0;
        let m: Vec<Vector3<f64>> = p
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let noise = Vector3::new(rng.random_range(-px..px), rng.random_range(-px..px), 0.0);
                let q = truth * p + noise;
                if k % 10 < 3 {
                    // Outlier: a wrong track up to 40 px away.
                    (q + Vector3::new(rng.random_range(-0.08..0.08), 0.05, 0.0)).normalize()
                } else {
                    q.normalize()
                }
            })
            .collect();
        let fit = fit_rotation(&p, &m, 2.0 * px, 3, 12).unwrap();
        let err = UnitQuaternion::from_matrix(&fit.rotation)
            .angle_to(&UnitQuaternion::from_rotation_matrix(&truth));
        assert!(err < 0.05f64.to_radians(), "error {} deg", err.to_degrees());
        assert!(fit.inliers >= 60 && fit.inliers <= 70, "{}", fit.inliers);
        let raw = fit_rotation(&p, &m, 2.0 * px, 0, 12).unwrap();
        let raw_err = UnitQuaternion::from_matrix(&raw.rotation)
            .angle_to(&UnitQuaternion::from_rotation_matrix(&truth));
        assert!(raw_err > 4.0 * err, "trimmed {err}, untrimmed {raw_err}");
    }

    /// Too few bearings, or all on one ray (rank 1), give no fit.
    #[test]
    fn refuses_degenerate_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let p = bearings(&mut rng, 5);
        assert!(fit_rotation(&p, &p, 1e-3, 2, 12).is_none());
        let same = vec![Vector3::z(); 20];
        assert!(fit_rotation(&same, &same, 1e-3, 2, 12).is_none());
    }
}
