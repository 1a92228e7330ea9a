//! Two-view epipolar geometry: the fundamental matrix by RANSAC over the normalised 8-point
//! algorithm, for verifying that two images see the same place when no 3-D points exist
//! (no depth and no baseline to triangulate from).
//!
//! **Model.** Pixels `x₁ = (u₁, v₁, 1)ᵀ` in image 1 and `x₂` in image 2 of the same scene point
//! satisfy `x₂ᵀ F x₁ = 0`, with `F = K₂⁻ᵀ [t]ₓ R K₁⁻¹` for `camera2_from_camera1 = (R, t)` and
//! intrinsics `K₁, K₂`. `F` has 7 degrees of freedom (rank 2, defined up to scale), so it needs
//! no intrinsics: pixels of any pinhole cameras work, undistorted.
//!
//! **Estimation** (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., alg. 11.1): each image's
//! points are translated to their centroid and scaled to a mean distance of √2 (`T₁`, `T₂`);
//! the 8-point linear system `A f = 0` is solved for the right singular vector of `A` with the
//! smallest singular value (the eigenvector of `AᵀA`); the rank-2 constraint is enforced by
//! zeroing `F̂`'s smallest singular value; `F = T₂ᵀ F̂ T₁`, scaled to unit Frobenius norm.
//!
//! **Error** (H&Z eq. 11.9): the Sampson distance, the first-order geometric distance of the pair
//! to the variety `x₂ᵀ F x₁ = 0` in the joint 4-D pixel space,
//! `d² = (x₂ᵀFx₁)² / ((Fx₁)₁² + (Fx₁)₂² + (Fᵀx₂)₁² + (Fᵀx₂)₂²)`, in pixels.
//!
//! **RANSAC**: 8-point samples of distinct pairs, inliers at `d < max_px`; the best sample model
//! is re-fitted on its inliers (twice, re-counting each time). Iteration stops at `iterations` or
//! once the adaptive bound `N = ln(1 − confidence) / ln(1 − w⁸)` is reached (w: the best inlier
//! ratio so far).
//!
//! A fundamental matrix is degenerate for a planar scene or a camera that only rotates (any
//! homography-compatible `F` fits); the inlier *count* stays meaningful there, which is all a
//! place check needs, but `F` itself must not be decomposed into a motion then.

use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector2, Vector3};
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

use crate::error::GeometryError;
use crate::ransac::draws_needed;

/// Fundamental-matrix RANSAC settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FundamentalParams {
    /// Maximum number of 8-point samples.
    pub iterations: usize,
    /// Sampson distance of an inlier, pixels.
    pub max_px: f64,
    /// Confidence of the adaptive early stop.
    pub confidence: f64,
    /// Seed of the ChaCha8 generator (reproducible results).
    pub seed: u64,
}

impl Default for FundamentalParams {
    fn default() -> Self {
        Self {
            iterations: 2000,
            max_px: 2.0,
            confidence: 0.999,
            seed: 0,
        }
    }
}

/// Fundamental-matrix RANSAC result.
#[derive(Clone, Debug, PartialEq)]
pub struct FundamentalResult {
    /// `F` with `x₂ᵀ F x₁ = 0`, unit Frobenius norm; `None` when no sample gave a model.
    pub model: Option<Matrix3<f64>>,
    /// Inlier mask of the model (all false when there is none).
    pub inliers: Vec<bool>,
    /// Number of `true` entries of `inliers`.
    pub num_inliers: usize,
    /// Number of samples drawn.
    pub iterations: usize,
}

/// Sampson distance (pixels) of the pair `(x1, x2)` to `F` (see the module docs). Infinite when
/// the gradient vanishes (a pair at an epipole of a degenerate `F`).
pub fn sampson_distance(f: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let p1 = Vector3::new(x1.x, x1.y, 1.0);
    let p2 = Vector3::new(x2.x, x2.y, 1.0);
    let fx1 = f * p1;
    let ftx2 = f.transpose() * p2;
    let e = p2.dot(&fx1);
    let g = fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y;
    if g <= f64::MIN_POSITIVE {
        return f64::INFINITY;
    }
    (e * e / g).sqrt()
}

/// Similarity `T` that moves the points' centroid to the origin and their mean distance to √2.
fn normalising_transform(pts: &[Vector2<f64>], idx: &[usize]) -> Option<Matrix3<f64>> {
    let n = idx.len() as f64;
    let c = idx.iter().fold(Vector2::zeros(), |a, &i| a + pts[i]) / n;
    let mean_dist = idx.iter().map(|&i| (pts[i] - c).norm()).sum::<f64>() / n;
    if mean_dist.is_nan() || mean_dist <= 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// Normalised 8-point (least squares for more than 8 pairs) on the pairs `idx`; `None` when the
/// points of an image coincide.
pub fn eight_point(
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    idx: &[usize],
) -> Option<Matrix3<f64>> {
    if idx.len() < 8 {
        return None;
    }
    let t1 = normalising_transform(x1, idx)?;
    let t2 = normalising_transform(x2, idx)?;
    // AᵀA accumulated row by row: a = (u₂u₁, u₂v₁, u₂, v₂u₁, v₂v₁, v₂, u₁, v₁, 1), f row-major.
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for &i in idx {
        let a = t1 * Vector3::new(x1[i].x, x1[i].y, 1.0);
        let b = t2 * Vector3::new(x2[i].x, x2[i].y, 1.0);
        let row = SMatrix::<f64, 9, 1>::from_column_slice(&[
            b.x * a.x,
            b.x * a.y,
            b.x,
            b.y * a.x,
            b.y * a.y,
            b.y,
            a.x,
            a.y,
            1.0,
        ]);
        ata += row * row.transpose();
    }
    let eig = SymmetricEigen::new(ata);
    if eig.eigenvalues.iter().any(|l| !l.is_finite()) {
        return None;
    }
    // The eigenvector of the smallest eigenvalue. When the pairs do not determine F (a null
    // space of dimension > 1: a camera that did not move, or only rotated), this is one of the
    // matrices that fit them all; RANSAC judges it by its inliers like any other, so the same
    // image seen twice is still one place.
    let smallest = eig.eigenvalues.imin();
    let f = eig.eigenvectors.column(smallest);
    let fh = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    // Rank 2: zero the smallest singular value.
    let svd = fh.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    let smallest = s.imin();
    s[smallest] = 0.0;
    let f2 = u * Matrix3::from_diagonal(&s) * vt;
    let f = t2.transpose() * f2 * t1;
    let norm = f.norm();
    if !norm.is_finite() || norm <= 0.0 {
        return None;
    }
    Some(f / norm)
}

fn count_inliers(
    f: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    max_px: f64,
    mask: &mut [bool],
) -> usize {
    let mut n = 0;
    for ((a, b), m) in x1.iter().zip(x2).zip(mask.iter_mut()) {
        *m = sampson_distance(f, a, b) < max_px;
        n += usize::from(*m);
    }
    n
}

/// RANSAC fundamental matrix from pixel pairs `(x1[k], x2[k])` (see the module docs).
///
/// Errors on fewer than 8 pairs, mismatched lengths, non-finite coordinates or invalid
/// parameters; a degenerate configuration gives `model: None`.
pub fn ransac_fundamental(
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    p: &FundamentalParams,
) -> Result<FundamentalResult, GeometryError> {
    if x1.len() != x2.len() {
        return Err(GeometryError::LengthMismatch {
            source_len: x1.len(),
            target_len: x2.len(),
        });
    }
    if x1.len() < 8 {
        return Err(GeometryError::TooFewCorrespondences {
            need: 8,
            got: x1.len(),
        });
    }
    if x1
        .iter()
        .chain(x2)
        .any(|v| !v.x.is_finite() || !v.y.is_finite())
    {
        return Err(GeometryError::NonFinite("pixel pairs"));
    }
    if !p.max_px.is_finite() || p.max_px <= 0.0 {
        return Err(GeometryError::InvalidParameter {
            name: "max_px",
            reason: format!("{} must be finite and > 0", p.max_px),
        });
    }
    if p.confidence.is_nan() || p.confidence <= 0.0 || p.confidence >= 1.0 {
        return Err(GeometryError::InvalidParameter {
            name: "confidence",
            reason: format!("{} must lie in (0, 1)", p.confidence),
        });
    }
    let n = x1.len();
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let mut best: Option<Matrix3<f64>> = None;
    let mut best_mask = vec![false; n];
    let mut best_n = 0usize;
    let mut mask = vec![false; n];
    let mut needed = p.iterations;
    let mut it = 0;
    while it < needed.min(p.iterations) {
        it += 1;
        let idx = sample(&mut rng, n, 8).into_vec();
        let Some(f) = eight_point(x1, x2, &idx) else {
            continue;
        };
        let k = count_inliers(&f, x1, x2, p.max_px, &mut mask);
        if k <= best_n {
            continue;
        }
        // Re-fit on the inliers while that increases their number (at most twice).
        let (mut f_best, mut k_best) = (f, k);
        std::mem::swap(&mut best_mask, &mut mask);
        for _ in 0..2 {
            let inl: Vec<usize> = (0..n).filter(|&i| best_mask[i]).collect();
            let Some(g) = eight_point(x1, x2, &inl) else {
                break;
            };
            let kg = count_inliers(&g, x1, x2, p.max_px, &mut mask);
            if kg <= k_best {
                break;
            }
            (f_best, k_best) = (g, kg);
            std::mem::swap(&mut best_mask, &mut mask);
        }
        best = Some(f_best);
        best_n = k_best;
        needed = draws_needed(best_n as f64 / n as f64, 8, p.confidence, p.iterations);
    }
    // `best_mask` is the kept model's mask (each swap above moves the mask of the model being
    // kept into it), all false when no model was kept; `best_n` is its count.
    Ok(FundamentalResult {
        model: best,
        inliers: best_mask,
        num_inliers: best_n,
        iterations: it,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::so3::hat;
    use nalgebra::{Rotation3, Vector3};
    use rand::Rng;

    fn camera() -> Matrix3<f64> {
        Matrix3::new(520.0, 0.0, 320.0, 0.0, 515.0, 240.0, 0.0, 0.0, 1.0)
    }

    /// Pixels of random points seen by two cameras, `c2_from_c1 = (r, t)`.
    fn scene(
        n: usize,
        r: &Rotation3<f64>,
        t: &Vector3<f64>,
        seed: u64,
    ) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let k = camera();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        while a.len() < n {
            let p = Vector3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(2.0..8.0),
            );
            let q = r * p + t;
            if q.z < 0.5 {
                continue;
            }
            let (u1, u2) = (k * (p / p.z), k * (q / q.z));
            a.push(Vector2::new(u1.x, u1.y));
            b.push(Vector2::new(u2.x, u2.y));
        }
        (a, b)
    }

    fn truth(r: &Rotation3<f64>, t: &Vector3<f64>) -> Matrix3<f64> {
        let ki = camera().try_inverse().unwrap();
        let f = ki.transpose() * hat(t) * r.matrix() * ki;
        f / f.norm()
    }

    /// Distance between two unit-norm matrices up to sign.
    fn up_to_sign(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        (a - b).norm().min((a + b).norm())
    }

    #[test]
    fn sampson_distance_of_a_rectified_pair_is_the_row_offset_over_root_two() {
        // Rectified stereo: F = [e₁]ₓ, x₂ᵀFx₁ = v₁ − v₂ (epipolar lines are the image rows); the
        // closest pair on the variety moves each point by half the offset: d = |Δv| / √2.
        let f = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        let d = sampson_distance(&f, &Vector2::new(100.0, 50.0), &Vector2::new(80.0, 53.0));
        assert!((d - 3.0 / 2f64.sqrt()).abs() < 1e-12, "{d}");
        let on = sampson_distance(&f, &Vector2::new(10.0, 7.0), &Vector2::new(300.0, 7.0));
        assert!(on.abs() < 1e-12);
    }

    #[test]
    fn eight_point_recovers_the_true_fundamental_matrix_from_exact_pixels() {
        let r = Rotation3::from_euler_angles(0.05, -0.2, 0.1);
        let t = Vector3::new(0.8, -0.1, 0.2);
        let (a, b) = scene(40, &r, &t, 1);
        let idx: Vec<usize> = (0..a.len()).collect();
        let f = eight_point(&a, &b, &idx).unwrap();
        assert!(up_to_sign(&f, &truth(&r, &t)) < 1e-8);
        // Rank 2.
        assert!(f.svd(false, false).singular_values.min() < 1e-12);
        for (x, y) in a.iter().zip(&b) {
            assert!(sampson_distance(&f, x, y) < 1e-6);
        }
    }

    #[test]
    fn ransac_separates_gross_mismatches_from_noisy_true_pairs() {
        let r = Rotation3::from_euler_angles(-0.1, 0.3, 0.05);
        let t = Vector3::new(-0.5, 0.2, 0.4);
        let (mut a, mut b) = scene(200, &r, &t, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for p in b.iter_mut() {
            *p += Vector2::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3));
        }
        // 30 % of the pairs replaced by random pixels (true outliers unless they land on their
        // epipolar line by chance; the model is judged against the truth below).
        let outliers: Vec<usize> = (0..200).filter(|i| i % 10 < 3).collect();
        for &i in &outliers {
            b[i] = Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0));
        }
        let res = ransac_fundamental(&a, &b, &FundamentalParams::default()).unwrap();
        let f = res.model.expect("a model");
        let f_true = truth(&r, &t);
        let mut truly_out = 0;
        for &i in &outliers {
            if sampson_distance(&f_true, &a[i], &b[i]) > 2.0 {
                truly_out += 1;
                assert!(!res.inliers[i], "gross mismatch {i} kept as an inlier");
            }
        }
        assert!(truly_out > 50, "{truly_out}");
        for i in (0..200).filter(|i| i % 10 >= 3) {
            assert!(res.inliers[i], "true pair {i} lost");
        }
        assert_eq!(res.num_inliers, res.inliers.iter().filter(|m| **m).count());
        assert!(res.iterations < 2000, "adaptive stop: {}", res.iterations);
        // The model is close to the truth where the points are: the true pairs' distances to it.
        for i in (0..200).filter(|i| i % 10 >= 3) {
            assert!(sampson_distance(&f, &a[i], &b[i]) < 1.0);
        }
        a.truncate(7);
        b.truncate(7);
        assert!(matches!(
            ransac_fundamental(&a, &b, &FundamentalParams::default()),
            Err(GeometryError::TooFewCorrespondences { need: 8, got: 7 })
        ));
    }

    #[test]
    fn random_pairs_find_no_large_consensus() {
        // Unrelated pixels (a false place match): an 8-point model fits its sample and few others.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut pix = || Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0));
        let a: Vec<_> = (0..150).map(|_| pix()).collect();
        let b: Vec<_> = (0..150).map(|_| pix()).collect();
        let res = ransac_fundamental(&a, &b, &FundamentalParams::default()).unwrap();
        assert!(res.num_inliers < 30, "{}", res.num_inliers);
    }

    #[test]
    fn bad_input_is_refused_and_degenerate_input_gives_no_model() {
        let (a, mut b) = scene(20, &Rotation3::identity(), &Vector3::new(1.0, 0.0, 0.0), 5);
        let p = FundamentalParams::default();
        assert!(matches!(
            ransac_fundamental(&a, &b[..19], &p),
            Err(GeometryError::LengthMismatch { .. })
        ));
        b[3].x = f64::NAN;
        assert!(matches!(
            ransac_fundamental(&a, &b, &p),
            Err(GeometryError::NonFinite(_))
        ));
        let bad = FundamentalParams { max_px: 0.0, ..p };
        assert!(ransac_fundamental(&a, &a, &bad).is_err());
        // The same image twice (every pair has zero displacement): F is not determined, but a
        // skew-symmetric one fits every pair, and all are inliers.
        let res = ransac_fundamental(&a, &a, &p).unwrap();
        assert_eq!(res.num_inliers, a.len());
        // Every pixel the same: no sample determines F.
        let same = vec![Vector2::new(5.0, 5.0); 12];
        let res = ransac_fundamental(&same, &same, &p).unwrap();
        assert!(res.model.is_none());
        assert_eq!(res.num_inliers, 0);
    }
}
