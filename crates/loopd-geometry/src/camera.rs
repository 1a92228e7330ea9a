//! The camera model of loopd, server and client alike: pinhole intrinsics in pixels with
//! OpenCV's radial–tangential distortion `[k1, k2, p1, p2, k3]`.
//!
//! # Model
//! A camera-frame point `X = (x, y, z)` has normalised coordinates `(x/z, y/z)`. Distortion
//! acts on them (OpenCV's `projectPoints`):
//!
//! `r² = x² + y²`, `x_d = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
//! `y_d = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`,
//!
//! and the pixel is `u = fx·x_d + cx`, `v = fy·y_d + cy`. An *undistorted* (ideal) pixel is
//! `fx·x + cx`, `fy·y + cy`: what the [`Pinhole`] camera with the same `fx fy cx cy` sees.
//!
//! # Coefficient lists
//! One rule for every list: coefficients are read in OpenCV's order and a missing one is 0, so
//! `[]`, `[k1, k2, p1, p2]` and `[k1, k2, p1, p2, 0]` are the same camera; all zeros is no
//! distortion. (OpenCV accepts 4, 5, 8, 12 or 14; loopd validates 0, 4 or 5 at its edges.)

use nalgebra::{Matrix2x3, Vector2, Vector3};

/// Fixed-point iterations of [`Distortion::undistort_normalised`]: OpenCV's
/// `undistortPoints` default, enough for TUM fr1's `k1 = 0.26` to reach 1e-6 px over the image.
pub const UNDISTORT_ITERATIONS: usize = 20;

/// OpenCV radial–tangential distortion coefficients (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Distortion {
    /// Radial `r²` coefficient.
    pub k1: f64,
    /// Radial `r⁴` coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Radial `r⁶` coefficient.
    pub k3: f64,
}

impl Distortion {
    /// From an OpenCV list `k1 k2 p1 p2 [k3 ...]`; a missing coefficient is 0, extra ones (the
    /// rational and thin-prism terms) are not modelled.
    pub fn from_coefficients(d: &[f64]) -> Self {
        let k = |i: usize| d.get(i).copied().unwrap_or(0.0);
        Self {
            k1: k(0),
            k2: k(1),
            p1: k(2),
            p2: k(3),
            k3: k(4),
        }
    }

    /// No distortion: every coefficient is 0.
    pub fn is_identity(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
            .iter()
            .all(|c| *c == 0.0)
    }

    /// Distorts normalised coordinates `(x, y)` → `(x_d, y_d)` (the forward model).
    pub fn distort_normalised(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Inverts [`Self::distort_normalised`] by OpenCV's fixed-point iteration
    /// (`x ← (x_d − Δx(x, y)) / radial(x, y)`, [`UNDISTORT_ITERATIONS`] times).
    pub fn undistort_normalised(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..UNDISTORT_ITERATIONS {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            x = (xd - dx) / radial;
            y = (yd - dy) / radial;
        }
        (x, y)
    }
}

/// A calibrated camera: pinhole intrinsics in pixels, OpenCV distortion and the image size.
/// This is the one camera type of the server's sessions, the wire and the client's datasets.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Camera {
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// OpenCV distortion `k1 k2 p1 p2 [k3]` (empty: none; see the module docs for short lists).
    pub distortion: Vec<f64>,
    /// Image width, pixels (0: not known yet).
    pub width: u32,
    /// Image height, pixels (0: not known yet).
    pub height: u32,
}

impl Camera {
    /// A camera without distortion.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            distortion: Vec::new(),
            width,
            height,
        }
    }

    /// The ideal pinhole camera with the same `fx fy cx cy`: the frame undistorted pixels are in.
    pub fn ideal(&self) -> Pinhole {
        Pinhole {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    /// The distortion model of [`Self::distortion`].
    pub fn distortion_model(&self) -> Distortion {
        Distortion::from_coefficients(&self.distortion)
    }

    /// True when a distortion coefficient is non-zero.
    pub fn is_distorted(&self) -> bool {
        !self.distortion_model().is_identity()
    }

    /// The ideal pixel of an image pixel `(u, v)` (unchanged without distortion).
    pub fn undistort_pixel(&self, u: f64, v: f64) -> (f64, f64) {
        let d = self.distortion_model();
        if d.is_identity() {
            return (u, v);
        }
        let (x, y) = d.undistort_normalised((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        (self.fx * x + self.cx, self.fy * y + self.cy)
    }

    /// The image pixel of an ideal pixel `(u, v)` (the forward model [`Self::undistort_pixel`]
    /// inverts; unchanged without distortion).
    pub fn distort_pixel(&self, u: f64, v: f64) -> (f64, f64) {
        let d = self.distortion_model();
        if d.is_identity() {
            return (u, v);
        }
        let (xd, yd) = d.distort_normalised((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        (self.fx * xd + self.cx, self.fy * yd + self.cy)
    }
}

/// Pinhole intrinsics in pixels (no distortion): `u = fx·x/z + cx`, `v = fy·y/z + cy`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
}

impl Pinhole {
    /// TUM fr1's pinhole intrinsics (640×480), for tests.
    #[cfg(test)]
    pub(crate) fn tum_fr1() -> Self {
        Self {
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3,
        }
    }

    /// Projects a camera-frame point to pixels; `None` if it is not in front of the camera
    /// (`z ≤ 0`) or not finite.
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p_cam.z.is_nan() || p_cam.z <= 0.0 || !p_cam.iter().all(|c| c.is_finite()) {
            return None;
        }
        Some(Vector2::new(
            self.fx * p_cam.x / p_cam.z + self.cx,
            self.fy * p_cam.y / p_cam.z + self.cy,
        ))
    }

    /// The bearing `K⁻¹·[u, v, 1]ᵀ = [(u − cx)/fx, (v − cy)/fy, 1]ᵀ` of a pixel (`z = 1`).
    pub fn bearing(&self, uv: &Vector2<f64>) -> Vector3<f64> {
        Vector3::new((uv.x - self.cx) / self.fx, (uv.y - self.cy) / self.fy, 1.0)
    }

    /// The camera-frame point at inverse depth `inv_depth` (1 / trajectory units) on the ray of
    /// pixel `uv`: `bearing(uv) / inv_depth`, whose `z` is `1 / inv_depth`. The caller keeps
    /// `inv_depth > 0`.
    pub fn unproject(&self, uv: &Vector2<f64>, inv_depth: f64) -> Vector3<f64> {
        self.bearing(uv) / inv_depth
    }

    /// `∂π/∂q` at a camera-frame point `q` with `q_z ≠ 0` (2×3, pixels per unit).
    pub fn project_jacobian(&self, q: &Vector3<f64>) -> Matrix2x3<f64> {
        let iz = 1.0 / q.z;
        Matrix2x3::new(
            self.fx * iz,
            0.0,
            -self.fx * q.x * iz * iz,
            0.0,
            self.fy * iz,
            -self.fy * q.y * iz * iz,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// TUM fr1's calibration (its dataset README).
    fn tum_fr1() -> Camera {
        Camera {
            distortion: vec![0.262383, -0.953104, -0.005358, 0.002628, 1.163314],
            ..Camera::pinhole(517.306408, 516.469215, 318.643040, 255.313989, 640, 480)
        }
    }

    /// An independent transcription of OpenCV's `projectPoints` distortion (expanded powers,
    /// not Horner's form), for the round trip.
    fn opencv_distort(c: &Camera, u: f64, v: f64) -> (f64, f64) {
        let d = &c.distortion;
        let (x, y) = ((u - c.cx) / c.fx, (v - c.cy) / c.fy);
        let r2 = x * x + y * y;
        let radial = 1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
        let xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
        let yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
        (c.fx * xd + c.cx, c.fy * yd + c.cy)
    }

    #[test]
    fn undistortion_inverts_the_opencv_model_on_tum_fr1() {
        let c = tum_fr1();
        let (mut worst_inverse, mut worst_forward): (f64, f64) = (0.0, 0.0);
        for i in 0..=16 {
            for j in 0..=12 {
                let (u, v) = (i as f64 * 40.0, j as f64 * 40.0);
                let (ud, vd) = opencv_distort(&c, u, v);
                let (fu, fv) = c.distort_pixel(u, v);
                worst_forward = worst_forward.max((fu - ud).hypot(fv - vd));
                let (uu, vu) = c.undistort_pixel(ud, vd);
                worst_inverse = worst_inverse.max((uu - u).hypot(vu - v));
            }
        }
        assert!(
            worst_forward < 1e-9,
            "forward model differs by {worst_forward} px"
        );
        assert!(
            worst_inverse < 1e-3,
            "worst round-trip error {worst_inverse} px"
        );
    }

    #[test]
    fn short_and_zero_coefficient_lists_follow_one_rule() {
        let base = Camera::pinhole(500.0, 500.0, 320.0, 240.0, 640, 480);
        let four = Camera {
            distortion: vec![0.1, -0.05, 0.001, 0.002],
            ..base.clone()
        };
        let five = Camera {
            distortion: vec![0.1, -0.05, 0.001, 0.002, 0.0],
            ..base.clone()
        };
        let zeros = Camera {
            distortion: vec![0.0; 5],
            ..base.clone()
        };
        for (u, v) in [(10.0, 20.0), (600.0, 470.0), (320.0, 240.0)] {
            assert_eq!(four.distort_pixel(u, v), five.distort_pixel(u, v));
            assert_eq!(four.undistort_pixel(u, v), five.undistort_pixel(u, v));
            assert_eq!(zeros.undistort_pixel(u, v), (u, v));
            assert_eq!(base.distort_pixel(u, v), (u, v));
        }
        assert!(four.is_distorted() && !zeros.is_distorted() && !base.is_distorted());
    }
}
