//! SO(3) helpers shared by [`crate::SE3`] and [`crate::Sim3`]: hat map, exponential and logarithm
//! through unit quaternions, and the SO(3) left Jacobian `V(ω)` with its inverse.
//!
//! Rotations are stored as unit quaternions because composition keeps them accurate and because
//! the logarithm `θ = 2·atan2(‖v‖, w)` stays well conditioned near θ = π, where the usual
//! `(R − Rᵀ)/2` formula loses all precision in the rotation axis.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Skew-symmetric matrix `ω^` such that `ω^ · v = ω × v`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// `sin(x) / x`, exact to double precision for every `x` (Taylor series below 1e-4).
pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        let x2 = x * x;
        1.0 - x2 / 6.0 + x2 * x2 / 120.0
    } else {
        x.sin() / x
    }
}

/// SO(3) exponential: the rotation by angle `‖ω‖` (radians) about the axis `ω / ‖ω‖`.
pub fn exp(w: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = w.norm();
    let half = 0.5 * theta;
    // sin(θ/2)/θ = ½·sinc(θ/2): no division by a small θ.
    let k = 0.5 * sinc(half);
    UnitQuaternion::new_unchecked(Quaternion::new(half.cos(), k * w.x, k * w.y, k * w.z))
}

/// SO(3) logarithm: the rotation vector `ω` with `‖ω‖ ∈ [0, π]`.
///
/// At exactly θ = π the sign of the axis is arbitrary (both are valid logarithms).
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    // Choose the hemisphere w ≥ 0 so that θ ≤ π.
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    let factor = if n < 1e-8 {
        // θ/ n = 2·atan2(n, w)/n = (2/w)(1 − n²/(3w²) + …)
        2.0 / w * (1.0 - n * n / (3.0 * w * w))
    } else {
        2.0 * n.atan2(w) / n
    };
    v * factor
}

/// Coefficients `(a, b)` of the SO(3) left Jacobian `V(ω) = I + a·ω^ + b·ω^²`, with
/// `a = (1 − cos θ)/θ²`, `b = (θ − sin θ)/θ³`, stable at small θ.
pub fn left_jacobian_coefficients(theta: f64) -> (f64, f64) {
    if theta < 1e-2 {
        let t2 = theta * theta;
        (
            0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2 * t2 * t2 / 40320.0,
            1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362880.0,
        )
    } else {
        let s = (0.5 * theta).sin();
        (
            2.0 * s * s / (theta * theta),
            (theta - theta.sin()) / (theta * theta * theta),
        )
    }
}

/// SO(3) left Jacobian `V(ω) = Σ (ω^)ⁿ/(n+1)!`; `exp(ω + δ) ≈ exp(V(ω)·δ)·exp(ω)`.
pub fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let (a, b) = left_jacobian_coefficients(w.norm());
    let wx = hat(w);
    Matrix3::identity() + wx * a + wx * wx * b
}

/// Inverse of [`left_jacobian`]: `V⁻¹ = I − ½ω^ + c·ω^²` with
/// `c = (1 − θ·sin θ / (2(1 − cos θ)))/θ²`; valid for θ < 2π (logarithms have θ ≤ π).
pub fn left_jacobian_inverse(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    let c = if theta < 1e-2 {
        let t2 = theta * theta;
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0 + t2 * t2 * t2 / 1209600.0
    } else {
        let half = 0.5 * theta;
        // θ sin θ / (2(1 − cos θ)) = (θ/2)·cot(θ/2)
        (1.0 - half * half.cos() / half.sin()) / (theta * theta)
    };
    let wx = hat(w);
    Matrix3::identity() - wx * 0.5 + wx * wx * c
}
