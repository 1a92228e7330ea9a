//! Reprojection of an inverse-depth patch centre between two cameras, with Jacobians.
//!
//! Poses are `camera_from_world` (DPVO's convention inside the solver). A patch of source frame s
//! at pixel (u, v) with inverse depth d is the homogeneous point X_s = (x̄, ȳ, 1, d),
//! x̄ = (u − cx)/fx, ȳ = (v − cy)/fy. In target t, with `t_from_s = T_t·T_s⁻¹ = (R, τ)`,
//! P = R·(x̄, ȳ, 1) + τ·d (the target-frame point scaled by d), and the pixel is
//! (fx·Px/Pz + cx, fy·Py/Pz + cy).
//!
//! Jacobians are for DPVO's left update T ← Exp(ξ)·T with ξ = [ρ, ω]:
//! ∂P/∂ξ_t = [d·I, −P^], ∂P/∂ξ_s = −[d·I, −P^]·Ad(t_from_s), ∂P/∂d = τ.

use loopd_geometry::{Pinhole, SE3};
use nalgebra::{Matrix2x6, Matrix3x6, Vector2, Vector3};

/// Normalised ray (x̄, ȳ, 1) of pixel (u, v).
#[inline]
pub fn ray(k: &Pinhole, u: f64, v: f64) -> Vector3<f64> {
    Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0)
}

/// The depth-scaled target point P = R·ray + τ·d for `t_from_s`.
#[inline]
pub fn transform(t_from_s: &SE3, ray_s: &Vector3<f64>, inv_depth: f64) -> Vector3<f64> {
    t_from_s.rotation * ray_s + t_from_s.translation * inv_depth
}

/// Pixel of a depth-scaled camera point.
#[inline]
pub fn project(k: &Pinhole, p: &Vector3<f64>) -> Vector2<f64> {
    Vector2::new(k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy)
}

/// Reprojection with Jacobians w.r.t. the target pose, the source pose and the inverse depth.
pub struct Reprojection {
    pub pixel: Vector2<f64>,
    /// Homogeneous depth Pz (the point is in front when Pz > 0).
    pub z: f64,
    pub j_target: Matrix2x6<f64>,
    pub j_source: Matrix2x6<f64>,
    pub j_depth: Vector2<f64>,
}

/// Project with Jacobians (see the module doc for the convention).
pub fn reproject(
    k: &Pinhole,
    t_from_s: &SE3,
    ray_s: &Vector3<f64>,
    inv_depth: f64,
) -> Reprojection {
    let p = transform(t_from_s, ray_s, inv_depth);
    let iz = 1.0 / p.z;
    let mut jp = nalgebra::Matrix2x3::zeros();
    jp[(0, 0)] = k.fx * iz;
    jp[(0, 2)] = -k.fx * p.x * iz * iz;
    jp[(1, 1)] = k.fy * iz;
    jp[(1, 2)] = -k.fy * p.y * iz * iz;
    let mut dp = Matrix3x6::zeros();
    dp.fixed_view_mut::<3, 3>(0, 0).fill_diagonal(inv_depth);
    dp.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-loopd_geometry::so3::hat(&p)));
    let j_target = jp * dp;
    let j_source = -(j_target * t_from_s.adjoint());
    Reprojection {
        pixel: Vector2::new(k.fx * p.x * iz + k.cx, k.fy * p.y * iz + k.cy),
        z: p.z,
        j_target,
        j_source,
        j_depth: jp * t_from_s.translation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector6;

    /// Analytic Jacobians against central finite differences.
    #[test]
    fn jacobians_match_finite_differences() {
        let k = Pinhole {
            fx: 500.0,
            fy: 480.0,
            cx: 320.0,
            cy: 240.0,
        };
        let ts = SE3::exp(&Vector6::new(0.1, -0.2, 0.05, 0.05, -0.1, 0.2));
        let tt = SE3::exp(&Vector6::new(-0.3, 0.1, 0.2, -0.2, 0.1, 0.05));
        let r = ray(&k, 300.0, 200.0);
        let d = 0.7;
        let f = |tt: &SE3, ts: &SE3, d: f64| project(&k, &transform(&(tt * &ts.inverse()), &r, d));
        let an = reproject(&k, &(tt * ts.inverse()), &r, d);
        let h = 1e-6;
        for i in 0..6 {
            let mut e = Vector6::zeros();
            e[i] = h;
            let num_t =
                (f(&(SE3::exp(&e) * tt), &ts, d) - f(&(SE3::exp(&-e) * tt), &ts, d)) / (2.0 * h);
            let num_s =
                (f(&tt, &(SE3::exp(&e) * ts), d) - f(&tt, &(SE3::exp(&-e) * ts), d)) / (2.0 * h);
            assert!(
                (num_t - an.j_target.column(i)).norm() < 1e-4,
                "target {i}: {num_t} vs {}",
                an.j_target.column(i)
            );
            assert!(
                (num_s - an.j_source.column(i)).norm() < 1e-4,
                "source {i}: {num_s} vs {}",
                an.j_source.column(i)
            );
        }
        let num_d = (f(&tt, &ts, d + h) - f(&tt, &ts, d - h)) / (2.0 * h);
        assert!((num_d - an.j_depth).norm() < 1e-4);
    }
}
