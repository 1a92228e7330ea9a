//! 8-bit grayscale images: conversion, bilinear resize and the Gaussian blur ORB uses.
//!
//! Pixel `(x, y)` is column `x` (right), row `y` (down); the centre of pixel `(x, y)` is at
//! coordinates `(x, y)`.

use std::path::Path;

use crate::BovwError;

/// A row-major 8-bit grayscale image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl GrayImage {
    /// Wraps `data` (row-major, `width · height` bytes).
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self, BovwError> {
        if data.len() != width * height {
            return Err(BovwError::Image(format!(
                "{} bytes for a {width}×{height} image",
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Grayscale of a decoded image with OpenCV's `COLOR_BGR2GRAY` weights
    /// `Y = 0.299 R + 0.587 G + 0.114 B` (fixed point, rounded), as `cv::ORB` sees a BGR input
    /// after `cvtColor`.
    pub fn from_dynamic(img: &image::DynamicImage) -> Self {
        let rgb = img.to_rgb8();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let data = rgb
            .pixels()
            .map(|p| {
                let [r, g, b] = p.0;
                ((r as u32 * 4899 + g as u32 * 9617 + b as u32 * 1868 + 8192) >> 14) as u8
            })
            .collect();
        Self {
            width: w,
            height: h,
            data,
        }
    }

    /// Decodes a JPEG/PNG file and converts it to grayscale.
    pub fn open(path: &Path) -> Result<Self, BovwError> {
        let img = image::open(path).map_err(|e| BovwError::Decode {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Ok(Self::from_dynamic(&img))
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn data(&self) -> &[u8] {
        &self.data
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }

    /// A copy of the `w × h` window whose top-left pixel is `(x0, y0)`.
    pub fn crop(&self, x0: usize, y0: usize, w: usize, h: usize) -> Result<Self, BovwError> {
        if x0 + w > self.width || y0 + h > self.height {
            return Err(BovwError::Image(format!(
                "crop {w}×{h} at ({x0}, {y0}) outside {}×{}",
                self.width, self.height
            )));
        }
        let mut data = Vec::with_capacity(w * h);
        for y in y0..y0 + h {
            data.extend_from_slice(&self.data[y * self.width + x0..y * self.width + x0 + w]);
        }
        Ok(Self {
            width: w,
            height: h,
            data,
        })
    }

    /// Bilinear resize to `w × h` with centre-aligned sampling (as OpenCV `INTER_LINEAR`):
    /// destination pixel `x` samples source coordinate `(x + 0.5)·(W/w) − 0.5`, clamped.
    pub fn resize_bilinear(&self, w: usize, h: usize) -> Self {
        let sx = self.width as f32 / w as f32;
        let sy = self.height as f32 / h as f32;
        let taps = |n_dst: usize, n_src: usize, s: f32| -> Vec<(usize, usize, f32)> {
            (0..n_dst)
                .map(|i| {
                    let f = ((i as f32 + 0.5) * s - 0.5).clamp(0.0, (n_src - 1) as f32);
                    let i0 = f.floor() as usize;
                    let i1 = (i0 + 1).min(n_src - 1);
                    (i0, i1, f - i0 as f32)
                })
                .collect()
        };
        let xt = taps(w, self.width, sx);
        let yt = taps(h, self.height, sy);
        let mut data = vec![0u8; w * h];
        for (y, &(y0, y1, fy)) in yt.iter().enumerate() {
            let r0 = &self.data[y0 * self.width..(y0 + 1) * self.width];
            let r1 = &self.data[y1 * self.width..(y1 + 1) * self.width];
            for (x, &(x0, x1, fx)) in xt.iter().enumerate() {
                let top = r0[x0] as f32 * (1.0 - fx) + r0[x1] as f32 * fx;
                let bot = r1[x0] as f32 * (1.0 - fx) + r1[x1] as f32 * fx;
                data[y * w + x] = (top * (1.0 - fy) + bot * fy + 0.5) as u8;
            }
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }

    /// Separable Gaussian blur, 7 × 7 kernel, σ = 2, border `reflect-101` (`gfedcb|abcdefgh|gfedcba`),
    /// as `cv::GaussianBlur(img, img, Size(7, 7), 2, 2, BORDER_REFLECT_101)` in ORB before the
    /// descriptors are sampled. Rounded to nearest.
    pub fn gaussian_blur_7x7_sigma2(&self) -> Self {
        let mut k = [0f32; 7];
        for (i, v) in k.iter_mut().enumerate() {
            let d = i as f32 - 3.0;
            *v = (-d * d / (2.0 * 4.0)).exp();
        }
        let sum: f32 = k.iter().sum();
        k.iter_mut().for_each(|v| *v /= sum);
        let (w, h) = (self.width, self.height);
        let reflect = |i: isize, n: usize| -> usize {
            let n = n as isize;
            if n == 1 {
                return 0;
            }
            let mut i = i;
            while i < 0 || i >= n {
                i = if i < 0 { -i } else { 2 * n - 2 - i };
            }
            i as usize
        };
        let mut tmp = vec![0f32; w * h];
        for y in 0..h {
            let row = &self.data[y * w..(y + 1) * w];
            for x in 0..w {
                let mut acc = 0.0;
                for (t, kv) in k.iter().enumerate() {
                    acc += kv * row[reflect(x as isize + t as isize - 3, w)] as f32;
                }
                tmp[y * w + x] = acc;
            }
        }
        let mut data = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (t, kv) in k.iter().enumerate() {
                    acc += kv * tmp[reflect(y as isize + t as isize - 3, h) * w + x];
                }
                data[y * w + x] = (acc + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }
}
