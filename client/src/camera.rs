//! The odometry's camera: undistortion (once per image, keeping the intrinsics) and crop.
//!
//! As DPVO's `stream.py` does with `cv2.undistort(image, K, dist)`, a distorted image is
//! resampled so that pixel (u, v) of the output sees the ray ((u − cx)/fx, (v − cy)/fy, 1): the
//! output is an ideal pinhole image with the *same* K. Output pixels whose source lies outside the
//! input are marked invalid (no patches are placed there). The result is then cropped
//! symmetrically to width and height multiples of [`Camera::multiple`] (16, as DPVO), shifting
//! cx and cy by the crop offsets.

use loopd_geometry::{Distortion, Pinhole};

use crate::dataset::CameraCalibration;
use crate::vo::image::ImageF32;

/// Why a calibration cannot be used by the odometry.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error(
        "image size {width}x{height} is too small for the odometry (needs at least 64x64 after cropping)"
    )]
    TooSmall { width: u32, height: u32 },
    #[error("image is {found_w}x{found_h}, the camera expects {want_w}x{want_h}")]
    Size {
        found_w: u32,
        found_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

/// Per output pixel: index of the top-left source pixel and the bilinear fractions.
#[derive(Debug, Clone, Copy)]
struct Tap {
    src: u32,
    ax: f32,
    ay: f32,
}

/// Undistortion + crop, prepared once for a calibration.
#[derive(Debug, Clone)]
pub struct Camera {
    /// Ideal pinhole intrinsics of the prepared (undistorted, cropped) images, pixels.
    pub intrinsics: Pinhole,
    /// Prepared image size.
    pub width: usize,
    pub height: usize,
    /// Crop offsets (left, top) in input pixels.
    pub crop: (usize, usize),
    in_width: usize,
    in_height: usize,
    /// Remap table over the cropped output, `None` when there is no distortion.
    taps: Option<Vec<Option<Tap>>>,
    /// The input's distortion, `None` when there is none.
    distortion: Option<Distortion>,
}

impl Camera {
    /// DPVO crops images to multiples of 16.
    pub const MULTIPLE: usize = 16;

    /// Prepare undistortion and crop for images of `calib.width × calib.height`.
    pub fn new(calib: &CameraCalibration) -> Result<Self, CameraError> {
        Self::with_multiple(calib, Self::MULTIPLE)
    }

    /// As [`Camera::new`], with a crop multiple other than 16.
    pub fn with_multiple(calib: &CameraCalibration, multiple: usize) -> Result<Self, CameraError> {
        let (w_in, h_in) = (calib.width as usize, calib.height as usize);
        let m = multiple.max(1);
        let (w, h) = (w_in / m * m, h_in / m * m);
        if w < 64 || h < 64 {
            return Err(CameraError::TooSmall {
                width: calib.width,
                height: calib.height,
            });
        }
        let crop = ((w_in - w) / 2, (h_in - h) / 2);
        let taps = calib
            .is_distorted()
            .then(|| build_taps(calib, w_in, h_in, crop, w, h));
        Ok(Self {
            intrinsics: Pinhole {
                fx: calib.fx,
                fy: calib.fy,
                cx: calib.cx - crop.0 as f64,
                cy: calib.cy - crop.1 as f64,
            },
            width: w,
            height: h,
            crop,
            in_width: w_in,
            in_height: h_in,
            taps,
            distortion: calib.is_distorted().then(|| calib.distortion_model()),
        })
    }

    /// Pixel of the *input* (distorted, uncropped) image that a pixel (u, v) of the prepared
    /// image was sampled from.
    pub fn to_input_pixel(&self, u: f64, v: f64) -> (f64, f64) {
        let k = &self.intrinsics;
        let (x, y) = ((u - k.cx) / k.fx, (v - k.cy) / k.fy);
        let (xd, yd) = match &self.distortion {
            Some(d) => d.distort_normalised(x, y),
            None => (x, y),
        };
        (
            k.fx * xd + k.cx + self.crop.0 as f64,
            k.fy * yd + k.cy + self.crop.1 as f64,
        )
    }

    /// Undistort and crop a grey input image. Returns the image and a validity mask (true where
    /// the output pixel's source lies inside the input).
    pub fn prepare(&self, img: &image::GrayImage) -> Result<(ImageF32, Vec<bool>), CameraError> {
        if (img.width() as usize, img.height() as usize) != (self.in_width, self.in_height) {
            return Err(CameraError::Size {
                found_w: img.width(),
                found_h: img.height(),
                want_w: self.in_width as u32,
                want_h: self.in_height as u32,
            });
        }
        let raw = img.as_raw();
        let mut out = ImageF32::new(self.width, self.height);
        let mut valid = vec![true; self.width * self.height];
        match &self.taps {
            None => {
                for y in 0..self.height {
                    let src = &raw[(y + self.crop.1) * self.in_width + self.crop.0..];
                    let row = &mut out.data[y * self.width..(y + 1) * self.width];
                    for (o, &v) in row.iter_mut().zip(src) {
                        *o = v as f32;
                    }
                }
            }
            Some(taps) => {
                let w = self.in_width;
                for (i, tap) in taps.iter().enumerate() {
                    match tap {
                        None => valid[i] = false,
                        Some(t) => {
                            let s = t.src as usize;
                            let (a, b, c, d) = (
                                raw[s] as f32,
                                raw[s + 1] as f32,
                                raw[s + w] as f32,
                                raw[s + w + 1] as f32,
                            );
                            let top = a + t.ax * (b - a);
                            let bot = c + t.ax * (d - c);
                            out.data[i] = top + t.ay * (bot - top);
                        }
                    }
                }
            }
        }
        Ok((out, valid))
    }
}

fn build_taps(
    c: &CameraCalibration,
    w_in: usize,
    h_in: usize,
    crop: (usize, usize),
    w: usize,
    h: usize,
) -> Vec<Option<Tap>> {
    let d = Distortion::from_coefficients(&c.distortion);
    let mut taps = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = ((x + crop.0) as f64, (y + crop.1) as f64);
            let (xd, yd) = d.distort_normalised((u - c.cx) / c.fx, (v - c.cy) / c.fy);
            let (us, vs) = (c.fx * xd + c.cx, c.fy * yd + c.cy);
            let ok = us >= 0.0 && vs >= 0.0 && us <= (w_in - 1) as f64 && vs <= (h_in - 1) as f64;
            taps.push(ok.then(|| {
                let x0 = (us.floor() as usize).min(w_in - 2);
                let y0 = (vs.floor() as usize).min(h_in - 2);
                Tap {
                    src: (y0 * w_in + x0) as u32,
                    ax: (us - x0 as f64) as f32,
                    ay: (vs - y0 as f64) as f32,
                }
            }));
        }
    }
    taps
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An image rendered through the distortion model, then undistorted, matches the ideal
    /// pinhole rendering of the same smooth pattern.
    #[test]
    fn undistort_inverts_opencv_distortion() {
        let calib = CameraCalibration {
            fx: 517.306408,
            fy: 516.469215,
            cx: 318.643040,
            cy: 255.313989,
            distortion: vec![0.262383, -0.953104, -0.005358, 0.002628, 1.163314],
            width: 640,
            height: 480,
        };
        let d = Distortion::from_coefficients(&calib.distortion);
        // Pattern as a function of the normalised ray.
        let pattern = |x: f64, y: f64| 127.5 + 100.0 * (9.0 * x).sin() * (7.0 * y).cos();
        // Distorted image: pixel (u, v) sees the ray whose distortion lands on (u, v); find it by
        // fixed-point iteration (as cv::undistortPoints).
        let distorted = image::GrayImage::from_fn(640, 480, |u, v| {
            let (ud, vd) = (
                (u as f64 - calib.cx) / calib.fx,
                (v as f64 - calib.cy) / calib.fy,
            );
            let (mut x, mut y) = (ud, vd);
            for _ in 0..50 {
                let (xd, yd) = d.distort_normalised(x, y);
                x += ud - xd;
                y += vd - yd;
            }
            image::Luma([pattern(x, y).round() as u8])
        });
        let cam = Camera::new(&calib).unwrap();
        assert_eq!((cam.width, cam.height, cam.crop), (640, 480, (0, 0)));
        let (out, valid) = cam.prepare(&distorted).unwrap();
        let mut max_err: f64 = 0.0;
        for y in (20..460).step_by(7) {
            for x in (20..620).step_by(7) {
                if !valid[y * 640 + x] {
                    continue;
                }
                let ideal = pattern(
                    (x as f64 - calib.cx) / calib.fx,
                    (y as f64 - calib.cy) / calib.fy,
                );
                max_err = max_err.max((out.get(x, y) as f64 - ideal).abs());
            }
        }
        assert!(max_err < 4.0, "max error {max_err} grey levels");
    }

    #[test]
    fn crop_to_multiple_shifts_principal_point() {
        let calib = CameraCalibration::pinhole(700.0, 700.0, 610.0, 185.0, 1241, 376);
        let cam = Camera::new(&calib).unwrap();
        assert_eq!((cam.width, cam.height), (1232, 368));
        assert_eq!(cam.crop, (4, 4));
        assert_eq!((cam.intrinsics.cx, cam.intrinsics.cy), (606.0, 181.0));
        let img = image::GrayImage::from_fn(1241, 376, |x, y| image::Luma([((x + y) % 251) as u8]));
        let (out, _) = cam.prepare(&img).unwrap();
        assert_eq!(
            out.get(0, 0),
            8.0,
            "pixel (0, 0) is input pixel (4, 4) = 4 + 4"
        );
    }
}
