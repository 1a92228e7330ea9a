//! The [`LieGroup`] trait implemented by [`crate::SE3`] (D = 6) and [`crate::Sim3`] (D = 7), and
//! the Jacobians shared by both groups.
//!
//! Conventions: `Exp(ξ + δ) ≈ Exp(J_l(ξ)·δ)·Exp(ξ) ≈ Exp(ξ)·Exp(J_r(ξ)·δ)`, `J_r(ξ) = J_l(−ξ)`, and
//! `Log(X·Exp(δ)) ≈ Log(X) + J_r⁻¹(Log X)·δ`. Pose perturbations are on the right (crate root).

use nalgebra::{Matrix4, SMatrix, SVector, Vector3};

use crate::quadrature::gauss_legendre_01;

/// A matrix Lie group of dimension `D` with the operations an optimiser needs.
pub trait LieGroup<const D: usize>: Copy + Sized + Send + Sync {
    /// The identity element.
    fn identity() -> Self;
    /// Exponential map from the tangent space at the identity.
    fn exp(xi: &SVector<f64, D>) -> Self;
    /// Logarithm (rotation angle in `[0, π]`).
    fn log(&self) -> SVector<f64, D>;
    /// Group product `self · other`.
    fn compose(&self, other: &Self) -> Self;
    /// Group inverse.
    fn inverse(&self) -> Self;
    /// Adjoint: `X·Exp(ξ)·X⁻¹ = Exp(Ad_X·ξ)`.
    fn adjoint(&self) -> SMatrix<f64, D, D>;
    /// Homogeneous 4×4 matrix of the transform.
    fn to_matrix(&self) -> Matrix4<f64>;
    /// Action on a point (`a_from_b` maps a point of `b` into `a`).
    fn act(&self, p: &Vector3<f64>) -> Vector3<f64>;
    /// `∂(X·Exp(δ)·p)/∂δ` at δ = 0 (3×D).
    fn act_jacobian(&self, p: &Vector3<f64>) -> SMatrix<f64, 3, D>;

    /// `a⁻¹·b`, e.g. `world_from_i⁻¹ · world_from_j = i_from_j`.
    fn between(a: &Self, b: &Self) -> Self {
        a.inverse().compose(b)
    }

    /// Left Jacobian `J_l(ξ) = Σ ad(ξ)ⁿ/(n+1)! = ∫₀¹ Ad(Exp(s·ξ)) ds`.
    ///
    /// Evaluated by 16-point Gauss–Legendre quadrature of the closed-form adjoint, which is
    /// an entire function of `s`; this needs no small-angle or small-σ branches of its own (the
    /// branches live in `Exp`) and is exact to rounding for rotations up to π and |σ| ≲ 14.
    fn left_jacobian(xi: &SVector<f64, D>) -> SMatrix<f64, D, D> {
        let mut j = SMatrix::<f64, D, D>::zeros();
        for &(s, w) in gauss_legendre_01() {
            j += Self::exp(&(xi * s)).adjoint() * w;
        }
        j
    }

    /// Right Jacobian `J_r(ξ) = J_l(−ξ)`.
    fn right_jacobian(xi: &SVector<f64, D>) -> SMatrix<f64, D, D> {
        Self::left_jacobian(&(-xi))
    }

    /// `J_l(ξ)⁻¹`; `None` only where `J_l` is singular (rotation angle 2π, never for a `log`).
    fn left_jacobian_inverse(xi: &SVector<f64, D>) -> Option<SMatrix<f64, D, D>> {
        Self::left_jacobian(xi).try_inverse()
    }

    /// `J_r(ξ)⁻¹`; `None` only where `J_r` is singular.
    fn right_jacobian_inverse(xi: &SVector<f64, D>) -> Option<SMatrix<f64, D, D>> {
        Self::right_jacobian(xi).try_inverse()
    }
}

/// `ψ(−A) = I + ½·A + A²/12 − A⁴/720 + A⁶/30240 − A⁸/1209600 + A¹⁰/47900160`, the Bernoulli
/// series of `ψ(x) = x/(eˣ − 1)` at `x = −A`: with `A = ad(ξ)` it is `J_r(ξ)⁻¹`. The series
/// converges for a spectral radius of `A` below 2π; its first omitted term is
/// `≈ 2·(radius/2π)¹²` relative, below 1e-15 up to a radius of 0.3, where callers use it.
pub(crate) fn bernoulli_series<const D: usize>(a: &SMatrix<f64, D, D>) -> SMatrix<f64, D, D> {
    let id = SMatrix::<f64, D, D>::identity();
    let a2 = a * a;
    // Horner in A²: A²·(1/12 + A²·(−1/720 + A²·(1/30240 + A²·(−1/1209600 + A²/47900160)))).
    let mut p = a2 * (1.0 / 47_900_160.0) + id * (-1.0 / 1_209_600.0);
    p = a2 * p + id * (1.0 / 30_240.0);
    p = a2 * p + id * (-1.0 / 720.0);
    p = a2 * p + id * (1.0 / 12.0);
    id + a * 0.5 + a2 * p
}

/// Residual of a relative-pose measurement and its Jacobians.
#[derive(Clone, Copy, Debug)]
pub struct RelativeResidual<const D: usize> {
    /// `r = Log(z⁻¹ · T_i⁻¹ · T_j)`; zero when the poses agree with the measurement.
    pub residual: SVector<f64, D>,
    /// `∂r/∂δ_i` for `T_i ← T_i·Exp(δ_i)`: `−J_r⁻¹(r)·Ad(T_j⁻¹·T_i)`.
    pub d_i: SMatrix<f64, D, D>,
    /// `∂r/∂δ_j` for `T_j ← T_j·Exp(δ_j)`: `J_r⁻¹(r)`.
    pub d_j: SMatrix<f64, D, D>,
}

/// Evaluates the relative residual of poses `t_i = world_from_i`, `t_j = world_from_j` against a
/// measured `i_from_j` (`z`). Returns `None` if `J_r(r)` is singular (a residual rotation of 2π,
/// which a logarithm never produces).
pub fn relative_residual<G: LieGroup<D>, const D: usize>(
    t_i: &G,
    t_j: &G,
    z_i_from_j: &G,
) -> Option<RelativeResidual<D>> {
    let i_from_j = G::between(t_i, t_j);
    let r = z_i_from_j.inverse().compose(&i_from_j).log();
    let jr_inv = G::right_jacobian_inverse(&r)?;
    let d_i = -(jr_inv * i_from_j.inverse().adjoint());
    Some(RelativeResidual {
        residual: r,
        d_i,
        d_j: jr_inv,
    })
}
