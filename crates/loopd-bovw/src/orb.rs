//! ORB (Rublee et al., ICCV 2011) as `cv::ORB::create()` configures it: oriented FAST ranked by
//! the Harris response on an image pyramid, intensity-centroid orientation and rotated BRIEF
//! with the learned 256-pair pattern.
//!
//! Per pyramid level `l` (scale `s_l = 1.2^l`, size `round(W / s_l) × round(H / s_l)`, each level
//! bilinearly resized from the previous one):
//! 1. FAST-9 (threshold 20, non-max suppression); drop corners closer than `edge_threshold` (31)
//!    to the border; keep the `2·n_l` best by FAST score;
//! 2. Harris response `R = det M − 0.04 (tr M)²` over a 7 × 7 block of Sobel-like gradients
//!    (OpenCV's `HarrisResponses`, same scaling); keep the `n_l` best, where the level budgets
//!    form a geometric series `n_l ∝ 1.2^{−l}` summing to `n_features` (500);
//! 3. angle `θ = atan2(m01, m10)` of the intensity centroid over the radius-15 disc;
//! 4. descriptor on the level blurred with a 7 × 7, σ = 2 Gaussian: bit `i` is
//!    `I(R_θ p1_i) < I(R_θ p2_i)` with `R_θ (x, y) = (x cos θ − y sin θ, x sin θ + y cos θ)`,
//!    rounded to the nearest pixel.
//!
//! Keypoint coordinates are reported in level-0 pixels with the resize's centre alignment,
//! `x_0 = (x_l + 0.5)·(W / W_l) − 0.5` (OpenCV uses `x_l · s_l`; the difference is under a pixel).
//! Angles are in degrees in `[0, 360)`, measured from `+x` towards `+y` (image `y` is down).

use crate::fast;
use crate::pattern::BIT_PATTERN_31;
use crate::{BovwError, GrayImage};

/// A 256-bit binary descriptor; bit `i` is bit `i % 8` of byte `i / 8`.
pub type Descriptor = [u8; 32];

/// Hamming distance between two descriptors (number of differing bits, 0..=256).
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    let mut d = 0;
    for i in 0..4 {
        let x = u64::from_le_bytes(a[8 * i..8 * i + 8].try_into().unwrap_or([0; 8]));
        let y = u64::from_le_bytes(b[8 * i..8 * i + 8].try_into().unwrap_or([0; 8]));
        d += (x ^ y).count_ones();
    }
    d
}

/// ORB parameters; `Default` is `cv::ORB::create()`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbParams {
    pub n_features: usize,
    pub scale_factor: f32,
    pub n_levels: usize,
    pub edge_threshold: usize,
    pub fast_threshold: u8,
    /// Side of the descriptor / orientation patch (31).
    pub patch_size: usize,
}

impl Default for OrbParams {
    fn default() -> Self {
        Self {
            n_features: 500,
            scale_factor: 1.2,
            n_levels: 8,
            edge_threshold: 31,
            fast_threshold: 20,
            patch_size: 31,
        }
    }
}

/// An ORB keypoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Position in level-0 pixels.
    pub x: f32,
    pub y: f32,
    /// Diameter of the described patch in level-0 pixels (`31 · 1.2^level`).
    pub size: f32,
    /// Orientation in degrees, `[0, 360)`.
    pub angle: f32,
    /// Harris response (OpenCV scaling).
    pub response: f32,
    /// Pyramid level.
    pub octave: usize,
}

/// Keypoints and their descriptors (same order).
#[derive(Debug, Clone, Default)]
pub struct OrbFeatures {
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
}

/// Feature budget per level: `n_0 = N (1 − f) / (1 − f^L)`, `n_{l+1} = n_l f` rounded,
/// `f = 1 / scale_factor`, the last level takes the remainder (OpenCV `computeKeyPoints`).
pub fn features_per_level(p: &OrbParams) -> Vec<usize> {
    let factor = 1.0f32 / p.scale_factor;
    let mut desired = p.n_features as f32 * (1.0 - factor) / (1.0 - factor.powi(p.n_levels as i32));
    let mut out = Vec::with_capacity(p.n_levels);
    let mut sum = 0usize;
    for _ in 0..p.n_levels.saturating_sub(1) {
        let n = desired.round() as usize;
        out.push(n);
        sum += n;
        desired *= factor;
    }
    out.push(p.n_features.saturating_sub(sum));
    out
}

/// `u_max[v]`: half-width of the radius-`half` disc at row offset `v` (OpenCV's symmetric table).
fn disc_half_widths(half: usize) -> Vec<i32> {
    let hp = half as f64;
    let mut umax = vec![0i32; half + 2];
    let vmax = (hp * 2f64.sqrt() / 2.0 + 1.0).floor() as usize;
    let vmin = (hp * 2f64.sqrt() / 2.0).ceil() as usize;
    for (v, u) in umax.iter_mut().enumerate().take(vmax + 1) {
        *u = ((hp * hp - (v * v) as f64).sqrt()).round() as i32;
    }
    let mut v0 = 0usize;
    let mut v = half;
    while v >= vmin {
        while umax[v0] == umax[v0 + 1] {
            v0 += 1;
        }
        umax[v] = v0 as i32;
        v0 += 1;
        if v == 0 {
            break;
        }
        v -= 1;
    }
    umax
}

/// OpenCV `HarrisResponses` at integer pixel `(x, y)`, block 7, k = 0.04.
fn harris(img: &GrayImage, x: usize, y: usize) -> f32 {
    const BLOCK: i32 = 7;
    let r = BLOCK / 2;
    let w = img.width() as isize;
    let d = img.data();
    let (mut a, mut b, mut c) = (0i64, 0i64, 0i64);
    for dy in -r..=r {
        for dx in -r..=r {
            let p = (y as isize + dy as isize) * w + x as isize + dx as isize;
            let at = |o: isize| d[(p + o) as usize] as i64;
            let ix = (at(1) - at(-1)) * 2 + (at(-w + 1) - at(-w - 1)) + (at(w + 1) - at(w - 1));
            let iy = (at(w) - at(-w)) * 2 + (at(w - 1) - at(-w - 1)) + (at(w + 1) - at(-w + 1));
            a += ix * ix;
            b += iy * iy;
            c += ix * iy;
        }
    }
    let scale = 1.0f32 / (4.0 * BLOCK as f32 * 255.0);
    let s4 = scale * scale * scale * scale;
    let (a, b, c) = (a as f32, b as f32, c as f32);
    (a * b - c * c - 0.04 * (a + b) * (a + b)) * s4
}

/// Intensity-centroid angle in degrees at integer pixel `(x, y)` (OpenCV `IC_Angle`).
fn ic_angle(img: &GrayImage, x: usize, y: usize, half: i32, umax: &[i32]) -> f32 {
    let w = img.width() as isize;
    let d = img.data();
    let center = y as isize * w + x as isize;
    let at = |o: isize| d[(center + o) as usize] as i32;
    let (mut m01, mut m10) = (0i32, 0i32);
    for u in -half..=half {
        m10 += u * at(u as isize);
    }
    for v in 1..=half {
        let mut v_sum = 0;
        let dmax = umax[v as usize];
        for u in -dmax..=dmax {
            let plus = at(u as isize + v as isize * w);
            let minus = at(u as isize - v as isize * w);
            v_sum += plus - minus;
            m10 += u * (plus + minus);
        }
        m01 += v * v_sum;
    }
    let deg = (m01 as f32).atan2(m10 as f32).to_degrees();
    if deg < 0.0 { deg + 360.0 } else { deg }
}

/// Steered BRIEF on the blurred level image at integer pixel `(x, y)`.
fn describe(blurred: &GrayImage, x: usize, y: usize, angle_deg: f32) -> Descriptor {
    let (b, a) = angle_deg.to_radians().sin_cos();
    let w = blurred.width() as isize;
    let d = blurred.data();
    let center = y as isize * w + x as isize;
    let sample = |px: i8, py: i8| -> u8 {
        let (px, py) = (px as f32, py as f32);
        let ix = (px * a - py * b).round() as isize;
        let iy = (px * b + py * a).round() as isize;
        d[(center + iy * w + ix) as usize]
    };
    let mut desc = [0u8; 32];
    for (i, p) in BIT_PATTERN_31.iter().enumerate() {
        if sample(p[0], p[1]) < sample(p[2], p[3]) {
            desc[i / 8] |= 1 << (i % 8);
        }
    }
    desc
}

/// Keeps the `n` entries with the largest `key` (stable: earlier entries win ties).
fn retain_best<T>(v: &mut Vec<T>, n: usize, key: impl Fn(&T) -> f32) {
    if v.len() > n {
        v.sort_by(|a, b| key(b).total_cmp(&key(a)));
        v.truncate(n);
    }
}

/// ORB detector and descriptor.
#[derive(Debug, Clone)]
pub struct OrbExtractor {
    params: OrbParams,
    per_level: Vec<usize>,
    umax: Vec<i32>,
}

impl OrbExtractor {
    pub fn new(params: OrbParams) -> Result<Self, BovwError> {
        if params.n_levels == 0 || params.scale_factor <= 1.0 || params.n_features == 0 {
            return Err(BovwError::Params(format!(
                "ORB needs n_levels ≥ 1, scale_factor > 1 and n_features ≥ 1, got {params:?}"
            )));
        }
        if params.patch_size != 31 || params.edge_threshold < 19 {
            return Err(BovwError::Params(format!(
                "the learned pattern needs patch_size 31 and edge_threshold ≥ 19, got {} and {}",
                params.patch_size, params.edge_threshold
            )));
        }
        Ok(Self {
            per_level: features_per_level(&params),
            umax: disc_half_widths(params.patch_size / 2),
            params,
        })
    }

    pub fn params(&self) -> &OrbParams {
        &self.params
    }

    /// Intensity-centroid angle (degrees) and Harris response at integer pixel `(x, y)` of a
    /// level image, as the detector computes them; `None` within `edge_threshold` of the border.
    pub fn measure(&self, img: &GrayImage, x: usize, y: usize) -> Option<(f32, f32)> {
        let e = self.params.edge_threshold;
        if x < e || y < e || x + e >= img.width() || y + e >= img.height() {
            return None;
        }
        let half = (self.params.patch_size / 2) as i32;
        Some((ic_angle(img, x, y, half, &self.umax), harris(img, x, y)))
    }

    /// Steered-BRIEF descriptors of a level image at integer pixels `(x, y)` with angles in
    /// degrees (the image is blurred first, as in the detector). Points within
    /// `edge_threshold` of the border are refused.
    pub fn describe_at(
        &self,
        img: &GrayImage,
        points: &[(usize, usize, f32)],
    ) -> Result<Vec<Descriptor>, BovwError> {
        let e = self.params.edge_threshold;
        if let Some(p) = points
            .iter()
            .find(|p| p.0 < e || p.1 < e || p.0 + e >= img.width() || p.1 + e >= img.height())
        {
            return Err(BovwError::Params(format!(
                "point ({}, {}) is within {e} px of the border of a {}×{} image",
                p.0,
                p.1,
                img.width(),
                img.height()
            )));
        }
        let blurred = img.gaussian_blur_7x7_sigma2();
        Ok(points
            .iter()
            .map(|&(x, y, a)| describe(&blurred, x, y, a))
            .collect())
    }

    /// Detects up to `n_features` keypoints and computes their descriptors.
    pub fn detect_and_compute(&self, img: &GrayImage) -> OrbFeatures {
        let p = &self.params;
        let half = (p.patch_size / 2) as i32;
        let edge = p.edge_threshold;
        let mut out = OrbFeatures::default();
        let mut level_img = img.clone();
        for level in 0..p.n_levels {
            if level > 0 {
                let s = p.scale_factor.powi(level as i32);
                let w = (img.width() as f32 / s).round() as usize;
                let h = (img.height() as f32 / s).round() as usize;
                if w <= 2 * edge || h <= 2 * edge {
                    break;
                }
                level_img = level_img.resize_bilinear(w, h);
            }
            let (w, h) = (level_img.width(), level_img.height());
            if w <= 2 * edge || h <= 2 * edge {
                break;
            }
            let mut corners: Vec<fast::FastCorner> =
                fast::detect(&level_img, p.fast_threshold, true)
                    .into_iter()
                    .filter(|c| c.x >= edge && c.y >= edge && c.x < w - edge && c.y < h - edge)
                    .collect();
            let n_level = self.per_level[level];
            retain_best(&mut corners, 2 * n_level, |c| c.score as f32);
            let mut scored: Vec<(fast::FastCorner, f32)> = corners
                .into_iter()
                .map(|c| (c, harris(&level_img, c.x, c.y)))
                .collect();
            retain_best(&mut scored, n_level, |s| s.1);
            if scored.is_empty() {
                continue;
            }
            let blurred = level_img.gaussian_blur_7x7_sigma2();
            let sx = img.width() as f32 / w as f32;
            let sy = img.height() as f32 / h as f32;
            let size = p.patch_size as f32 * p.scale_factor.powi(level as i32);
            for (c, response) in scored {
                let angle = ic_angle(&level_img, c.x, c.y, half, &self.umax);
                out.descriptors.push(describe(&blurred, c.x, c.y, angle));
                out.keypoints.push(Keypoint {
                    x: (c.x as f32 + 0.5) * sx - 0.5,
                    y: (c.y as f32 + 0.5) * sy - 0.5,
                    size,
                    angle,
                    response,
                    octave: level,
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_budget_matches_opencv_series() {
        // 500·(1 − 1/1.2)/(1 − 1.2^−8) = 108.6 → 109, 90, 75, 63, 52, 44, 36, remainder 31.
        assert_eq!(
            features_per_level(&OrbParams::default()),
            vec![109, 90, 75, 63, 52, 44, 36, 31]
        );
    }

    #[test]
    fn disc_table_is_symmetric_radius_15() {
        let u = disc_half_widths(15);
        assert_eq!(u[0], 15);
        assert_eq!(u[15], 3);
        // symmetric: the table read as rows equals the table read as columns
        for v in 0..=15usize {
            let count_cols = (0..=15usize).filter(|&w| u[w] >= v as i32).count() as i32 - 1;
            assert_eq!(u[v], count_cols, "row {v}");
        }
    }

    #[test]
    fn hamming_counts_bits() {
        let mut a = [0u8; 32];
        let mut b = [0u8; 32];
        a[0] = 0b1011;
        b[31] = 0xFF;
        assert_eq!(hamming(&a, &b), 3 + 8);
        assert_eq!(hamming(&a, &a), 0);
        assert_eq!(hamming(&[0xFF; 32], &[0; 32]), 256);
    }
}
