//! Umeyama (1991) least-squares similarity / rigid alignment of two point sets, in the form evo
//! uses (`evo/core/geometry.py: umeyama_alignment`).
//!
//! Given source points `x_k` and target points `y_k`, finds `(s, R, t)` minimising
//! `Σ‖y_k − (s·R·x_k + t)‖²`:
//! `μx, μy` means; `σx² = (1/n)Σ‖x − μx‖²`; `Σxy = (1/n)Σ(y − μy)(x − μx)ᵀ = U·D·Vᵀ`;
//! `S = diag(1, 1, det(U)·det(V) < 0 ? −1 : 1)`; `R = U·S·Vᵀ`; `s = tr(D·S)/σx²` (1 without
//! scale); `t = μy − s·R·μx`. The result is `target_from_source`.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::error::GeometryError;
use crate::sim3::Sim3;

/// Relative threshold on singular values of `Σxy` below which they count as zero.
const RANK_TOL: f64 = 1e-12;

/// Aligns `source` onto `target`: returns `target_from_source` with `p_t ≈ s·R·p_s + t`.
///
/// With `with_scale = false` the scale is fixed to 1 (SE(3) alignment).
///
/// # Errors
/// [`GeometryError::LengthMismatch`], [`GeometryError::TooFewPoints`] (< 3),
/// [`GeometryError::ZeroVariance`] (all source points coincide), [`GeometryError::Collinear`]
/// (cross-covariance of rank < 2, e.g. collinear points), [`GeometryError::NonFinite`].
pub fn umeyama(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Sim3, GeometryError> {
    if source.len() != target.len() {
        return Err(GeometryError::LengthMismatch {
            source_len: source.len(),
            target_len: target.len(),
        });
    }
    let n = source.len();
    if n < 3 {
        return Err(GeometryError::TooFewPoints(n));
    }
    let nf = n as f64;
    let mean_x = source.iter().sum::<Vector3<f64>>() / nf;
    let mean_y = target.iter().sum::<Vector3<f64>>() / nf;
    if !(mean_x.iter().all(|v| v.is_finite()) && mean_y.iter().all(|v| v.is_finite())) {
        return Err(GeometryError::NonFinite("Umeyama input points"));
    }
    let mut sigma_x = 0.0;
    let mut sigma_y = 0.0;
    let mut cov = Matrix3::<f64>::zeros();
    for (x, y) in source.iter().zip(target) {
        let dx = x - mean_x;
        let dy = y - mean_y;
        sigma_x += dx.norm_squared();
        sigma_y += dy.norm_squared();
        cov += dy * dx.transpose();
    }
    sigma_x /= nf;
    sigma_y /= nf;
    cov /= nf;
    let spread = mean_x.norm().max(1.0);
    if sigma_x <= (f64::EPSILON * spread).powi(2) || sigma_y <= (f64::EPSILON * spread).powi(2) {
        return Err(GeometryError::ZeroVariance);
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return Err(GeometryError::NonFinite("Umeyama cross-covariance SVD")),
    };
    let d = svd.singular_values;
    let d_max = d.max();
    let rank = d.iter().filter(|&&v| v > RANK_TOL * d_max).count();
    if rank < 2 {
        return Err(GeometryError::Collinear { rank });
    }
    let mut s_diag = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        // Flip the direction of the smallest singular value (evo: S[2, 2] = −1).
        let k_min = d.imin();
        s_diag[k_min] = -1.0;
    }
    let r = u * Matrix3::from_diagonal(&s_diag) * v_t;
    let scale = if with_scale {
        d.component_mul(&s_diag).sum() / sigma_x
    } else {
        1.0
    };
    let t = mean_y - r * mean_x * scale;
    let rotation =
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r));
    Sim3::try_from_parts(rotation, t, scale)
}
