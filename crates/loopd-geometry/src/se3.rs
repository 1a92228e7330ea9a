//! The rigid-motion group SE(3).
//!
//! An `SE3` named `a_from_b` maps coordinates in frame `b` into frame `a`:
//! `p_a = R·p_b + t`. Composition follows the names: `a_from_b * b_from_c = a_from_c`.
//! Tangent vectors are ordered `[ρ (translation, 3), ω (rotation vector, rad, 3)]`; the
//! perturbation convention of the whole crate is documented in the crate root.

use std::ops::Mul;

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};

use crate::lie::LieGroup;
use crate::so3;

/// A rigid transform `a_from_b`: `p_a = rotation · p_b + translation` (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SE3 {
    /// Rotation `R_a_from_b`.
    pub rotation: UnitQuaternion<f64>,
    /// Translation `t`: the origin of frame `b` expressed in frame `a`.
    pub translation: Vector3<f64>,
}

impl Default for SE3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl SE3 {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Builds the transform `p ↦ rotation·p + translation`.
    pub fn from_parts(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Builds a transform from a rotation matrix (re-orthonormalised through a quaternion) and a
    /// translation.
    pub fn from_rotation_matrix(rotation: &Matrix3<f64>, translation: Vector3<f64>) -> Self {
        let r = nalgebra::Rotation3::from_matrix(rotation);
        Self::from_parts(UnitQuaternion::from_rotation_matrix(&r), translation)
    }

    /// Exponential map. `xi = [ρ, ω]`: `R = exp(ω^)`, `t = V(ω)·ρ` with the SO(3) left Jacobian V.
    pub fn exp(xi: &Vector6<f64>) -> Self {
        let rho = xi.fixed_rows::<3>(0).into_owned();
        let omega = xi.fixed_rows::<3>(3).into_owned();
        Self {
            rotation: so3::exp(&omega),
            translation: so3::left_jacobian(&omega) * rho,
        }
    }

    /// Logarithm, the inverse of [`SE3::exp`], with `‖ω‖ ∈ [0, π]`; returns `[ρ, ω]`.
    pub fn log(&self) -> Vector6<f64> {
        let omega = so3::log(&self.rotation);
        let rho = so3::left_jacobian_inverse(&omega) * self.translation;
        let mut xi = Vector6::zeros();
        xi.fixed_rows_mut::<3>(0).copy_from(&rho);
        xi.fixed_rows_mut::<3>(3).copy_from(&omega);
        xi
    }

    /// The inverse transform: `a_from_b.inverse() = b_from_a`.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self {
            rotation: r_inv,
            translation: -(r_inv * self.translation),
        }
    }

    /// Composition `self * other` (`a_from_b * b_from_c = a_from_c`). The quaternion is
    /// renormalised so long chains do not drift off the unit sphere.
    pub fn compose(&self, other: &Self) -> Self {
        let q = self.rotation * other.rotation;
        Self {
            rotation: UnitQuaternion::new_normalize(q.into_inner()),
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// Maps a point of frame `b` into frame `a`: `R·p + t`.
    pub fn transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.act(&p.coords))
    }

    /// Maps a point, given as a vector of coordinates in frame `b`, into frame `a`: `R·p + t`.
    pub fn act(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// Rotates a direction (no translation).
    pub fn rotate_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v
    }

    /// Rotation matrix `R`.
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }

    /// Adjoint `Ad` with `X·Exp(ξ)·X⁻¹ = Exp(Ad·ξ)`: `[[R, t^R], [0, R]]` in `[ρ, ω]` order.
    pub fn adjoint(&self) -> Matrix6<f64> {
        let r = self.rotation_matrix();
        let mut ad = Matrix6::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(so3::hat(&self.translation) * r));
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad
    }

    /// Jacobian of `X·Exp(δ)·p` with respect to the right perturbation `δ = [ρ, ω]` at δ = 0:
    /// `[R, −R·p^]` (3×6).
    pub fn act_jacobian(&self, p: &Vector3<f64>) -> nalgebra::Matrix3x6<f64> {
        let r = self.rotation_matrix();
        let mut j = nalgebra::Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-r * so3::hat(p)));
        j
    }

    /// Homogeneous 4×4 matrix `[[R, t], [0, 1]]`.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.rotation_matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Converts to a nalgebra isometry (same transform).
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.translation), self.rotation)
    }

    /// Converts from a nalgebra isometry (same transform).
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        Self::from_parts(iso.rotation, iso.translation.vector)
    }
}

impl From<Isometry3<f64>> for SE3 {
    fn from(iso: Isometry3<f64>) -> Self {
        Self::from_isometry(&iso)
    }
}

impl From<SE3> for Isometry3<f64> {
    fn from(x: SE3) -> Self {
        x.to_isometry()
    }
}

impl Mul<SE3> for SE3 {
    type Output = SE3;
    fn mul(self, rhs: SE3) -> SE3 {
        self.compose(&rhs)
    }
}

impl Mul<&SE3> for &SE3 {
    type Output = SE3;
    fn mul(self, rhs: &SE3) -> SE3 {
        self.compose(rhs)
    }
}

impl LieGroup<6> for SE3 {
    fn identity() -> Self {
        SE3::identity()
    }
    fn exp(xi: &Vector6<f64>) -> Self {
        SE3::exp(xi)
    }
    fn log(&self) -> Vector6<f64> {
        SE3::log(self)
    }
    fn compose(&self, other: &Self) -> Self {
        SE3::compose(self, other)
    }
    fn inverse(&self) -> Self {
        SE3::inverse(self)
    }
    fn adjoint(&self) -> Matrix6<f64> {
        SE3::adjoint(self)
    }
    fn to_matrix(&self) -> Matrix4<f64> {
        SE3::to_matrix(self)
    }
    fn act(&self, p: &Vector3<f64>) -> Vector3<f64> {
        SE3::act(self, p)
    }
    fn act_jacobian(&self, p: &Vector3<f64>) -> nalgebra::Matrix3x6<f64> {
        SE3::act_jacobian(self, p)
    }
    /// `J_r(ξ)⁻¹` by the Bernoulli series of `ad(ξ)` for rotations up to
    /// [`JACOBIAN_SERIES_ANGLE`] (exact to rounding there: the eigenvalues of `ad` are `0, ±iθ`),
    /// else by inverting the quadrature [`LieGroup::right_jacobian`].
    fn right_jacobian_inverse(xi: &Vector6<f64>) -> Option<Matrix6<f64>> {
        if xi.fixed_rows::<3>(3).norm() <= JACOBIAN_SERIES_ANGLE {
            return Some(crate::lie::bernoulli_series(&ad(xi)));
        }
        Self::right_jacobian(xi).try_inverse()
    }
    /// `J_l(ξ)⁻¹ = J_r(−ξ)⁻¹`.
    fn left_jacobian_inverse(xi: &Vector6<f64>) -> Option<Matrix6<f64>> {
        Self::right_jacobian_inverse(&(-xi))
    }
}

/// Rotation angle (rad) up to which `J_r⁻¹` is evaluated by its series.
const JACOBIAN_SERIES_ANGLE: f64 = 0.3;

/// The SE(3) `ad(ξ)` in `[ρ, ω]` order, `d/du Ad(Exp(u·ξ))` at `u = 0`: `[[ω^, ρ^], [0, ω^]]`.
fn ad(xi: &Vector6<f64>) -> Matrix6<f64> {
    let wx = so3::hat(&xi.fixed_rows::<3>(3).into_owned());
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&wx);
    m.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&so3::hat(&xi.fixed_rows::<3>(0).into_owned()));
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&wx);
    m
}

#[cfg(test)]
mod jacobian_tests {
    use super::*;

    /// `ad` is the derivative of the closed-form adjoint (central differences of `Ad(Exp(uξ))`),
    /// and the series `J_r⁻¹` agrees with the inverse of the quadrature `J_r` (an independent
    /// evaluation) to rounding up to the switch angle, with large translations.
    #[test]
    fn series_inverse_matches_quadrature_and_ad_is_the_adjoints_derivative() {
        let x = Vector6::new(0.7, -1.2, 2.0, 0.3, -0.1, 0.2);
        let h = 1e-6;
        let num = (SE3::exp(&(x * h)).adjoint() - SE3::exp(&(x * -h)).adjoint()) / (2.0 * h);
        assert!((num - ad(&x)).norm() < 1e-8, "{}", (num - ad(&x)).norm());
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        for &(t, rho) in &[
            (0.0, 1.0),
            (1e-7, 1.0),
            (1e-3, 1e3),
            (0.1, 10.0),
            (0.299, 1e2),
        ] {
            let w = axis * t;
            let x = Vector6::new(0.4 * rho, -0.2 * rho, 0.9 * rho, w.x, w.y, w.z);
            let series = <SE3 as LieGroup<6>>::right_jacobian_inverse(&x).unwrap();
            let quad = <SE3 as LieGroup<6>>::right_jacobian(&x)
                .try_inverse()
                .unwrap();
            let err = (series - quad).norm() / quad.norm();
            assert!(err < 1e-13, "θ={t} |ρ|~{rho}: rel err {err:e}");
        }
    }
}
