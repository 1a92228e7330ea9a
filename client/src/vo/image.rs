//! Grey f32 images, bilinear sampling and image pyramids for the odometry.
//!
//! Pixel (x, y) is the centre of column x, row y; bilinear sampling at non-integer coordinates
//! interpolates the four neighbours, clamping at the border.

/// A grey image with `f32` intensities (0–255), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageF32 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl ImageF32 {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    pub fn from_gray(img: &image::GrayImage) -> Self {
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img.as_raw().iter().map(|&v| v as f32).collect(),
        }
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample at (x, y), coordinates clamped to the image.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let xm = (self.width - 1) as f32;
        let ym = (self.height - 1) as f32;
        let x = x.clamp(0.0, xm);
        let y = y.clamp(0.0, ym);
        let x0 = (x as usize).min(self.width.saturating_sub(2));
        let y0 = (y as usize).min(self.height.saturating_sub(2));
        let ax = x - x0 as f32;
        let ay = y - y0 as f32;
        let i = y0 * self.width + x0;
        let d = &self.data;
        let top = d[i] + ax * (d[i + 1] - d[i]);
        let bot = d[i + self.width] + ax * (d[i + self.width + 1] - d[i + self.width]);
        top + ay * (bot - top)
    }

    /// Bilinear sample at (x, y) known to lie in [0, w−2] × [0, h−2] (no clamping).
    #[inline]
    pub fn sample_inside(&self, x: f32, y: f32) -> f32 {
        let (x0, y0) = (x as usize, y as usize);
        let (ax, ay) = (x - x0 as f32, y - y0 as f32);
        let i = y0 * self.width + x0;
        let d = &self.data[i..i + self.width + 2];
        let top = d[0] + ax * (d[1] - d[0]);
        let bot = d[self.width] + ax * (d[self.width + 1] - d[self.width]);
        top + ay * (bot - top)
    }

    /// True when (x, y) lies at least `margin` pixels inside the image.
    #[inline]
    pub fn inside(&self, x: f32, y: f32, margin: f32) -> bool {
        x >= margin
            && y >= margin
            && x <= self.width as f32 - 1.0 - margin
            && y <= self.height as f32 - 1.0 - margin
    }

    /// Half-size image by 2×2 box averaging: pixel (x, y) of the result covers (2x..2x+1, 2y..2y+1),
    /// so a coordinate u at this level is (u − 0.5)/2 at the next.
    pub fn half(&self) -> Self {
        let w = self.width / 2;
        let h = self.height / 2;
        let mut out = Self::new(w, h);
        for y in 0..h {
            let r0 = &self.data[2 * y * self.width..];
            let r1 = &self.data[(2 * y + 1) * self.width..];
            let o = &mut out.data[y * w..(y + 1) * w];
            for (x, v) in o.iter_mut().enumerate() {
                *v = 0.25 * (r0[2 * x] + r0[2 * x + 1] + r1[2 * x] + r1[2 * x + 1]);
            }
        }
        out
    }
}

/// Coordinate at pyramid level `level` of a full-resolution coordinate (box-filter halving).
#[inline]
pub fn to_level(u: f32, level: usize) -> f32 {
    let s = (1u32 << level) as f32;
    (u + 0.5) / s - 0.5
}

/// Full-resolution coordinate of a coordinate at pyramid level `level`.
#[inline]
pub fn from_level(u: f32, level: usize) -> f32 {
    let s = (1u32 << level) as f32;
    (u + 0.5) * s - 0.5
}

/// An image pyramid: level 0 is the full image, level ℓ is halved ℓ times.
#[derive(Debug, Clone)]
pub struct Pyramid {
    pub levels: Vec<ImageF32>,
}

impl Pyramid {
    pub fn build(base: ImageF32, n_levels: usize) -> Self {
        let mut levels = vec![base];
        while levels.len() < n_levels.max(1) {
            let next = levels[levels.len() - 1].half();
            if next.width < 8 || next.height < 8 {
                break;
            }
            levels.push(next);
        }
        Self { levels }
    }
}
