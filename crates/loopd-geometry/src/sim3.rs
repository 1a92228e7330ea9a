//! The similarity group Sim(3): rotation, translation and a positive scale.
//!
//! A `Sim3` named `a_from_b` maps `p_a = s·R·p_b + t`. Tangent order is
//! `[ρ (3), ω (rotation vector, rad, 3), σ (log scale)]` with `s = e^σ`:
//! `Exp(ξ) = (R = exp(ω^), t = W(ω, σ)·ρ, s = e^σ)`, see [`crate::sim3_w`].

use std::ops::Mul;

use nalgebra::{Matrix3, Matrix4, Point3, SMatrix, SVector, UnitQuaternion, Vector3};

use crate::error::GeometryError;
use crate::lie::LieGroup;
use crate::se3::SE3;
use crate::sim3_w::w_matrix;
use crate::so3;

/// Sim(3) tangent vector `[ρ, ω, σ]`.
pub type Vector7 = SVector<f64, 7>;
/// 7×7 matrix on the Sim(3) tangent space.
pub type Matrix7 = SMatrix<f64, 7, 7>;

/// A similarity transform `a_from_b`: `p_a = scale · rotation · p_b + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    /// Rotation `R`.
    pub rotation: UnitQuaternion<f64>,
    /// Translation `t` (units of frame `a`).
    pub translation: Vector3<f64>,
    /// Scale `s > 0` (units of `a` per unit of `b`).
    pub scale: f64,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Sim3 {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }

    /// Builds `p ↦ scale·rotation·p + translation`. The caller guarantees `scale > 0`; use
    /// [`Sim3::try_from_parts`] for unchecked input.
    pub fn from_parts(
        rotation: UnitQuaternion<f64>,
        translation: Vector3<f64>,
        scale: f64,
    ) -> Self {
        Self {
            rotation,
            translation,
            scale,
        }
    }

    /// Like [`Sim3::from_parts`] but rejects a non-finite or non-positive scale or translation.
    pub fn try_from_parts(
        rotation: UnitQuaternion<f64>,
        translation: Vector3<f64>,
        scale: f64,
    ) -> Result<Self, GeometryError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(GeometryError::InvalidScale(scale));
        }
        if !translation.iter().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite("Sim3 translation"));
        }
        Ok(Self::from_parts(rotation, translation, scale))
    }

    /// A rigid transform as a similarity with scale 1.
    pub fn from_se3(x: &SE3) -> Self {
        Self::from_parts(x.rotation, x.translation, 1.0)
    }

    /// The rigid part `(R, t)`, dropping the scale.
    pub fn to_se3(&self) -> SE3 {
        SE3::from_parts(self.rotation, self.translation)
    }

    /// Exponential map of `ξ = [ρ, ω, σ]`.
    pub fn exp(xi: &Vector7) -> Self {
        let rho = xi.fixed_rows::<3>(0).into_owned();
        let omega = xi.fixed_rows::<3>(3).into_owned();
        let sigma = xi[6];
        Self {
            rotation: so3::exp(&omega),
            translation: w_matrix(&omega, sigma) * rho,
            scale: sigma.exp(),
        }
    }

    /// Logarithm `[ρ, ω, σ]` with `‖ω‖ ∈ [0, π]`, `σ = ln s`, `ρ = W(ω, σ)⁻¹·t`.
    pub fn log(&self) -> Vector7 {
        let omega = so3::log(&self.rotation);
        let sigma = self.scale.ln();
        let w = w_matrix(&omega, sigma);
        // W is invertible for θ ≤ π (its eigenvalues (e^{σ±iθ} − 1)/(σ ± iθ) vanish only at
        // σ = 0, θ = 2πk); the LU fallback to `t` is unreachable for a valid element.
        let rho = w.lu().solve(&self.translation).unwrap_or(self.translation);
        let mut xi = Vector7::zeros();
        xi.fixed_rows_mut::<3>(0).copy_from(&rho);
        xi.fixed_rows_mut::<3>(3).copy_from(&omega);
        xi[6] = sigma;
        xi
    }

    /// Inverse: `(s R, t)⁻¹ = (Rᵀ/s, −Rᵀt/s)`.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        let s_inv = 1.0 / self.scale;
        Self {
            rotation: r_inv,
            translation: -(r_inv * self.translation) * s_inv,
            scale: s_inv,
        }
    }

    /// Composition `a_from_b * b_from_c = a_from_c`: `(s₁s₂, R₁R₂, s₁R₁t₂ + t₁)`.
    pub fn compose(&self, other: &Self) -> Self {
        let q = self.rotation * other.rotation;
        Self {
            rotation: UnitQuaternion::new_normalize(q.into_inner()),
            translation: self.rotation * other.translation * self.scale + self.translation,
            scale: self.scale * other.scale,
        }
    }

    /// Maps a point of frame `b` into frame `a`: `s·R·p + t`.
    pub fn act(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p * self.scale + self.translation
    }

    /// Maps a point of frame `b` into frame `a`.
    pub fn transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.act(&p.coords))
    }

    /// Rotation matrix `R` (without the scale).
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }

    /// Adjoint in `[ρ, ω, σ]` order: `[[sR, t^R, −t], [0, R, 0], [0, 0, 1]]`.
    pub fn adjoint(&self) -> Matrix7 {
        let r = self.rotation_matrix();
        let mut ad = Matrix7::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&(r * self.scale));
        ad.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(so3::hat(&self.translation) * r));
        ad.fixed_view_mut::<3, 1>(0, 6)
            .copy_from(&(-self.translation));
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad[(6, 6)] = 1.0;
        ad
    }

    /// Jacobian of `X·Exp(δ)·p` with respect to the right perturbation δ at 0:
    /// `[sR, −sR·p^, sR·p]` (3×7).
    pub fn act_jacobian(&self, p: &Vector3<f64>) -> SMatrix<f64, 3, 7> {
        let sr = self.rotation_matrix() * self.scale;
        let mut j = SMatrix::<f64, 3, 7>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&sr);
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-sr * so3::hat(p)));
        j.fixed_view_mut::<3, 1>(0, 6).copy_from(&(sr * p));
        j
    }

    /// Homogeneous 4×4 matrix `[[sR, t], [0, 1]]`.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation_matrix() * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }
}

impl Mul<Sim3> for Sim3 {
    type Output = Sim3;
    fn mul(self, rhs: Sim3) -> Sim3 {
        self.compose(&rhs)
    }
}

impl Mul<&Sim3> for &Sim3 {
    type Output = Sim3;
    fn mul(self, rhs: &Sim3) -> Sim3 {
        self.compose(rhs)
    }
}

impl LieGroup<7> for Sim3 {
    fn identity() -> Self {
        Sim3::identity()
    }
    fn exp(xi: &Vector7) -> Self {
        Sim3::exp(xi)
    }
    fn log(&self) -> Vector7 {
        Sim3::log(self)
    }
    fn compose(&self, other: &Self) -> Self {
        Sim3::compose(self, other)
    }
    fn inverse(&self) -> Self {
        Sim3::inverse(self)
    }
    fn adjoint(&self) -> Matrix7 {
        Sim3::adjoint(self)
    }
    fn to_matrix(&self) -> Matrix4<f64> {
        Sim3::to_matrix(self)
    }
    fn act(&self, p: &Vector3<f64>) -> Vector3<f64> {
        Sim3::act(self, p)
    }
    fn act_jacobian(&self, p: &Vector3<f64>) -> SMatrix<f64, 3, 7> {
        Sim3::act_jacobian(self, p)
    }
    /// `J_r(ξ)⁻¹` by [`right_jacobian_inverse_series`] where it is exact to rounding, else by
    /// inverting the quadrature [`LieGroup::right_jacobian`].
    fn right_jacobian_inverse(xi: &Vector7) -> Option<Matrix7> {
        right_jacobian_inverse_series(xi).or_else(|| Self::right_jacobian(xi).try_inverse())
    }
    /// `J_l(ξ)⁻¹ = J_r(−ξ)⁻¹`.
    fn left_jacobian_inverse(xi: &Vector7) -> Option<Matrix7> {
        Self::right_jacobian_inverse(&(-xi))
    }
}

/// The Sim(3) `ad(ξ)` in `[ρ, ω, σ]` order, `d/du Ad(Exp(u·ξ))` at `u = 0`:
/// `[[ω^ + σI, ρ^, −ρ], [0, ω^, 0], [0, 0, 0]]` (production code evaluates its polynomials in
/// [`Blocks`]; the tests check both against each other).
#[cfg(test)]
pub(crate) fn ad(xi: &Vector7) -> Matrix7 {
    Blocks::ad(xi).to_matrix()
}

/// Spectral radius `√(θ² + σ²)` of `ad(ξ)` up to which [`right_jacobian_inverse_series`] is used.
pub(crate) const JACOBIAN_SERIES_RADIUS: f64 = 0.3;

/// Closed-form `J_r(ξ)⁻¹ = ψ(−ad ξ)`, `ψ(x) = x/(eˣ − 1) = Σ Bₙxⁿ/n!` (Bernoulli numbers):
/// `J_r⁻¹ = I + ½·ad + ad²/12 − ad⁴/720 + ad⁶/30240 − ad⁸/1209600 + ad¹⁰/47900160`, with
/// `ad = ad(ξ)` (see [`ad`]); `Log(X·Exp(δ)) ≈ Log(X) + J_r⁻¹(Log X)·δ`.
///
/// The eigenvalues of `ad(ξ)` are `0, 0, ±iθ, σ, σ ± iθ` (θ = ‖ω‖), so the series converges for
/// `√(θ² + σ²) < 2π` and its first omitted term is `≈ 2·(√(θ² + σ²)/2π)¹²` relative, below
/// 1e-15 for a radius up to [`JACOBIAN_SERIES_RADIUS`]. The translation `ρ` enters only the
/// nilpotent part and does not limit accuracy. Returns `None` above that radius (callers fall
/// back to quadrature); this is the regime of pose-graph residuals (odometry and loop edges near
/// the solution), so almost every edge takes this path.
///
/// Evaluated in the block structure that `ad(ξ)` and all its polynomials share ([`Blocks`]):
/// the same Horner scheme as [`crate::lie::bernoulli_series`] with 3×3 products, a third of the
/// dense 7×7 flops (the pose graph evaluates it for every edge at every iteration).
pub(crate) fn right_jacobian_inverse_series(xi: &Vector7) -> Option<Matrix7> {
    let theta2 = xi.fixed_rows::<3>(3).norm_squared();
    if theta2 + xi[6] * xi[6] > JACOBIAN_SERIES_RADIUS * JACOBIAN_SERIES_RADIUS {
        return None;
    }
    let a = Blocks::ad(xi);
    let a2 = a.mul(&a);
    // ψ(−A) = I + ½·A + A²·(1/12 + A²·(−1/720 + A²·(1/30240 + A²·(−1/1209600 + A²/47900160)))).
    let mut p = a2.scaled_plus_identity(1.0 / 47_900_160.0, -1.0 / 1_209_600.0);
    p = a2.mul(&p).scaled_plus_identity(1.0, 1.0 / 30_240.0);
    p = a2.mul(&p).scaled_plus_identity(1.0, -1.0 / 720.0);
    p = a2.mul(&p).scaled_plus_identity(1.0, 1.0 / 12.0);
    let mut out = a2.mul(&p);
    out.add_scaled(&a, 0.5);
    Some(out.scaled_plus_identity(1.0, 1.0).to_matrix())
}

/// A 7×7 matrix of the form `[[A, B, c], [0, D, 0], [0, 0, e]]` in `[ρ, ω, σ]` order: the form
/// of `ad(ξ)`, of the adjoint and of their products and sums (so of every polynomial in `ad`).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Blocks {
    a: Matrix3<f64>,
    b: Matrix3<f64>,
    c: Vector3<f64>,
    d: Matrix3<f64>,
    e: f64,
}

impl Blocks {
    /// `ad(ξ)`, see [`ad`].
    fn ad(xi: &Vector7) -> Self {
        let rho = xi.fixed_rows::<3>(0).into_owned();
        let wx = so3::hat(&xi.fixed_rows::<3>(3).into_owned());
        Self {
            a: wx + Matrix3::identity() * xi[6],
            b: so3::hat(&rho),
            c: -rho,
            d: wx,
            e: 0.0,
        }
    }

    /// The product `self · o`.
    fn mul(&self, o: &Self) -> Self {
        Self {
            a: self.a * o.a,
            b: self.a * o.b + self.b * o.d,
            c: self.a * o.c + self.c * o.e,
            d: self.d * o.d,
            e: self.e * o.e,
        }
    }

    /// `s·self + k·I`.
    fn scaled_plus_identity(&self, s: f64, k: f64) -> Self {
        let id = Matrix3::identity() * k;
        Self {
            a: self.a * s + id,
            b: self.b * s,
            c: self.c * s,
            d: self.d * s + id,
            e: self.e * s + k,
        }
    }

    /// `self += s·o`.
    fn add_scaled(&mut self, o: &Self, s: f64) {
        self.a += o.a * s;
        self.b += o.b * s;
        self.c += o.c * s;
        self.d += o.d * s;
        self.e += o.e * s;
    }

    fn to_matrix(self) -> Matrix7 {
        let mut m = Matrix7::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.a);
        m.fixed_view_mut::<3, 3>(0, 3).copy_from(&self.b);
        m.fixed_view_mut::<3, 1>(0, 6).copy_from(&self.c);
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.d);
        m[(6, 6)] = self.e;
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn xi(rho: [f64; 3], omega: [f64; 3], sigma: f64) -> Vector7 {
        Vector7::from_column_slice(&[rho[0], rho[1], rho[2], omega[0], omega[1], omega[2], sigma])
    }

    /// `ad` is the derivative of the closed-form adjoint: central differences of `Ad(Exp(uξ))`.
    #[test]
    fn ad_is_the_derivative_of_the_adjoint() {
        let x = xi([0.7, -1.2, 2.0], [0.3, -0.1, 0.2], -0.4);
        let h = 1e-6;
        let num = (Sim3::exp(&(x * h)).adjoint() - Sim3::exp(&(x * -h)).adjoint()) / (2.0 * h);
        assert!((num - ad(&x)).norm() < 1e-8, "{}", (num - ad(&x)).norm());
    }

    /// The block evaluation of the series is the dense one (`bernoulli_series(ad(ξ))`) to
    /// rounding.
    #[test]
    fn block_series_matches_the_dense_series() {
        for x in [
            xi([0.4, -0.2, 0.9], [0.1, 0.05, -0.2], 0.1),
            xi([40.0, 2.0, -9.0], [0.0, 0.0, 0.0], -0.29),
            xi([1e-3, 0.0, 5.0], [0.2, -0.2, 0.05], 0.0),
        ] {
            let dense = crate::lie::bernoulli_series(&ad(&x));
            let blocks = right_jacobian_inverse_series(&x).expect("inside the radius");
            let err = (dense - blocks).norm() / dense.norm();
            assert!(err < 1e-15, "{x}: rel err {err:e}");
        }
    }

    /// The series agrees with the inverse of the quadrature `J_r` (an independent evaluation)
    /// to rounding, up to the switch radius, with large translations and both signs of σ.
    #[test]
    fn series_matches_inverse_of_quadrature_jacobian() {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        for &(t, sigma, rho_scale) in &[
            (0.0, 0.0, 1.0),
            (1e-6, 1e-9, 1.0),
            (1e-3, -1e-3, 1e3),
            (0.1, 0.05, 10.0),
            (0.2, -0.2, 1.0),
            (0.29, 0.05, 1e2),
            (0.0, 0.299, 1e4),
            (0.212, 0.212, 50.0),
        ] {
            let w = axis * t;
            let x = xi(
                [0.4 * rho_scale, -0.2 * rho_scale, 0.9 * rho_scale],
                [w.x, w.y, w.z],
                sigma,
            );
            let series = right_jacobian_inverse_series(&x).expect("inside the radius");
            let quad = <Sim3 as LieGroup<7>>::right_jacobian(&x)
                .try_inverse()
                .expect("invertible");
            let err = (series - quad).norm() / quad.norm();
            assert!(
                err < 1e-13,
                "θ={t} σ={sigma} |ρ|~{rho_scale}: rel err {err:e}"
            );
        }
        let outside = xi([0.0; 3], [0.25, 0.0, 0.0], 0.2);
        assert!(right_jacobian_inverse_series(&outside).is_none());
    }
}
