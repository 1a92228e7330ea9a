//! The Sim(3) translation Jacobian `W(ω, σ) = ∫₀¹ e^{uσ}·exp(u·ω^) du = a·ω^ + b·ω^² + c·I`,
//! which maps the tangent translation `ρ` to the group translation: `t = W·ρ`.
//!
//! With θ = ‖ω‖:
//! `a = (1/θ)∫₀¹ e^{uσ} sin(uθ) du`, `b = (1/θ²)∫₀¹ e^{uσ}(1 − cos uθ) du`, `c = (e^σ − 1)/σ`.
//! For θ ≥ 0.5 the closed forms `a = (e^σ(σ·sinc θ − cos θ) + 1)/(σ² + θ²)` and
//! `b = (c − (e^σ(σ cos θ + θ sin θ) − σ)/(σ² + θ²))/θ²` are accurate. Near zero rotation (and in
//! particular near s = 1, σ = 0, where the closed forms are 0/0) they cancel catastrophically, so
//! there the defining integrals, with integrands rewritten as `u·e^{uσ}·sinc(uθ)` and
//! `½u²·e^{uσ}·sinc²(uθ/2)` (no division by θ or σ), are evaluated by Gauss–Legendre quadrature.
//! `c` uses `expm1`. At σ = 0 this reduces to the SO(3) left Jacobian (SE(3)'s `V`).

use nalgebra::{Matrix3, Vector3};

use crate::quadrature::gauss_legendre_01;
use crate::so3::{hat, sinc};

/// `c = (e^σ − 1)/σ`, exact near σ = 0.
fn exp_minus_one_over(sigma: f64) -> f64 {
    if sigma.abs() < 1e-9 {
        1.0 + 0.5 * sigma
    } else {
        sigma.exp_m1() / sigma
    }
}

/// Coefficients `(a, b, c)` of `W = a·ω^ + b·ω^² + c·I` for rotation angle θ and log-scale σ.
pub fn w_coefficients(theta: f64, sigma: f64) -> (f64, f64, f64) {
    let c = exp_minus_one_over(sigma);
    if theta >= 0.5 {
        let es = sigma.exp();
        let d = sigma * sigma + theta * theta;
        let a = (es * (sigma * sinc(theta) - theta.cos()) + 1.0) / d;
        let i_cos = (es * (sigma * theta.cos() + theta * theta.sin()) - sigma) / d;
        let b = (c - i_cos) / (theta * theta);
        (a, b, c)
    } else {
        let (mut a, mut b) = (0.0, 0.0);
        for &(u, w) in gauss_legendre_01() {
            let e = (u * sigma).exp();
            a += w * u * e * sinc(u * theta);
            let sh = sinc(0.5 * u * theta);
            b += w * 0.5 * u * u * e * sh * sh;
        }
        (a, b, c)
    }
}

/// The matrix `W(ω, σ)`.
pub fn w_matrix(omega: &Vector3<f64>, sigma: f64) -> Matrix3<f64> {
    let (a, b, c) = w_coefficients(omega.norm(), sigma);
    let wx = hat(omega);
    wx * a + wx * wx * b + Matrix3::identity() * c
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent reference: W by brute-force composite Simpson of `e^{uσ}·R(uω)`.
    fn w_simpson(omega: &Vector3<f64>, sigma: f64) -> Matrix3<f64> {
        let n = 20000;
        let mut acc = Matrix3::zeros();
        for k in 0..=n {
            let u = k as f64 / n as f64;
            let wgt = if k == 0 || k == n {
                1.0
            } else if k % 2 == 1 {
                4.0
            } else {
                2.0
            };
            let r = crate::so3::exp(&(omega * u))
                .to_rotation_matrix()
                .into_inner();
            acc += r * ((u * sigma).exp() * wgt);
        }
        acc / (3.0 * n as f64)
    }

    #[test]
    fn matches_brute_force_integral_on_both_branches() {
        for &(theta, sigma) in &[
            (0.0, 0.0),
            (1e-6, 0.0),
            (0.0, 1e-7),
            (1e-6, 1e-6),
            (0.3, -2.0),
            (0.49, 0.01),
            (0.51, 0.01),
            (0.51, 0.0),
            (2.0, 3.0),
            (std::f64::consts::PI - 1e-6, 6.9),
            (1.0, -6.9),
        ] {
            let omega = Vector3::new(0.6, -0.8, 0.0) * theta;
            let w = w_matrix(&omega, sigma);
            let r = w_simpson(&omega, sigma);
            let err = (w - r).norm() / r.norm();
            assert!(err < 1e-12, "θ={theta} σ={sigma}: rel err {err}");
        }
    }

    #[test]
    fn reduces_to_so3_left_jacobian_at_unit_scale() {
        for &theta in &[0.0, 1e-6, 0.2, 0.7, 3.0] {
            let omega = Vector3::new(0.0, 0.6, 0.8) * theta;
            let d = (w_matrix(&omega, 0.0) - crate::so3::left_jacobian(&omega)).norm();
            assert!(d < 1e-14, "θ={theta}: {d}");
        }
    }

    #[test]
    fn branches_agree_at_the_switch() {
        for &sigma in &[-5.0, -0.1, 0.0, 1e-8, 0.4, 6.0] {
            let lo = w_coefficients(0.5 - 1e-12, sigma);
            let hi = w_coefficients(0.5, sigma);
            assert!((lo.0 - hi.0).abs() < 1e-12 * lo.0.abs().max(1.0));
            assert!(
                (lo.1 - hi.1).abs() < 1e-11 * lo.1.abs().max(1.0),
                "{lo:?} {hi:?}"
            );
        }
    }
}
