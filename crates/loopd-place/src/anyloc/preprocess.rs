//! AnyLoc image preprocessing (`AnyLoc/AnyLoc: demo/anyloc_vlad_generate.py`).
//!
//! RGB u8 → `[0, 1]` (`ToTensor`) → ImageNet normalisation `(x − mean)/std` with
//! mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225) → resize of the *normalised* image
//! (bicubic, A = −0.75, no antialias; see [`crate::dinov2::interp`]) → centre crop to
//! `(⌊H/14⌋·14, ⌊W/14⌋·14)` with torchvision's offset `round((H − h)/2)` (round half to even,
//! as Python's `round`).

use serde::{Deserialize, Serialize};

use crate::dinov2::interp::{axis_ratio, bicubic_hwc};
use crate::error::{PlaceError, Result};

/// ImageNet channel means (RGB).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// How an image is resized before the crop to multiples of the patch size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ResizeRule {
    /// The AnyLoc demo: if the long side exceeds `max_side` (1024), scale so that it equals
    /// `max_side`, the short side `int(short · max_side / long)`; smaller images are kept.
    LongSide {
        /// Largest allowed long side in pixels.
        max_side: usize,
    },
    /// The AnyLoc benchmarks' hard resize (`480 × 640`, height × width), aspect not kept.
    /// Note: loopd resizes with the same bicubic filter as the demo; the benchmark loaders
    /// (`dvgl_benchmark/datasets_ws.py`, `transforms.functional.resize`) use torchvision's
    /// default *bilinear* filter, so this option is close to, not bit-equal with, them.
    Fixed {
        /// Output height in pixels.
        height: usize,
        /// Output width in pixels.
        width: usize,
    },
    /// No resize, crop only.
    None,
}

impl Default for ResizeRule {
    fn default() -> Self {
        Self::LongSide { max_side: 1024 }
    }
}

impl ResizeRule {
    /// The AnyLoc benchmark setting: 480 × 640, cropped to 476 × 630 (34 × 45 patches).
    pub const BENCHMARK: Self = Self::Fixed {
        height: 480,
        width: 640,
    };

    /// Target size for an `h × w` input.
    pub fn target(self, h: usize, w: usize) -> (usize, usize) {
        match self {
            Self::LongSide { max_side } if h.max(w) > max_side => {
                if h >= w {
                    (max_side, w * max_side / h)
                } else {
                    (h * max_side / w, max_side)
                }
            }
            Self::Fixed { height, width } => (height, width),
            _ => (h, w),
        }
    }
}

/// A normalised image, channels first (`[3, height, width]`, row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct Normalised {
    /// `3 · height · width` values.
    pub chw: Vec<f32>,
    /// Rows (a multiple of the patch size).
    pub height: usize,
    /// Columns (a multiple of the patch size).
    pub width: usize,
}

fn round_half_even_half(d: usize) -> usize {
    // round(d / 2) with ties to even.
    let f = d / 2;
    if !d.is_multiple_of(2) && !f.is_multiple_of(2) {
        f + 1
    } else {
        f
    }
}

/// Preprocesses an RGB image given as `height × width × 3` bytes.
pub fn preprocess_rgb(
    rgb: &[u8],
    (height, width): (usize, usize),
    rule: ResizeRule,
    patch: usize,
) -> Result<Normalised> {
    if rgb.len() != height * width * 3 || height == 0 || width == 0 {
        return Err(PlaceError::Input(format!(
            "RGB buffer of {} bytes does not match {height} × {width} × 3",
            rgb.len()
        )));
    }
    let mut hwc: Vec<f32> = rgb
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let c = i % 3;
            (v as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]
        })
        .collect();
    let (th, tw) = rule.target(height, width);
    let (mut h, mut w) = (height, width);
    if (th, tw) != (h, w) {
        if th == 0 || tw == 0 {
            return Err(PlaceError::Input(format!(
                "resize of {h} × {w} gives an empty image"
            )));
        }
        let ratios = (axis_ratio(h, th, None), axis_ratio(w, tw, None));
        hwc = bicubic_hwc(&hwc, (h, w, 3), (th, tw), ratios);
        (h, w) = (th, tw);
    }
    let (ch, cw) = (h / patch * patch, w / patch * patch);
    if ch == 0 || cw == 0 {
        return Err(PlaceError::Input(format!(
            "image of {h} × {w} (after resize) is smaller than one {patch} × {patch} patch"
        )));
    }
    let (top, left) = (round_half_even_half(h - ch), round_half_even_half(w - cw));
    let mut chw = vec![0.0f32; 3 * ch * cw];
    for y in 0..ch {
        for x in 0..cw {
            let s = ((top + y) * w + left + x) * 3;
            for c in 0..3 {
                chw[(c * ch + y) * cw + x] = hwc[s + c];
            }
        }
    }
    Ok(Normalised {
        chw,
        height: ch,
        width: cw,
    })
}

/// Preprocesses a decoded image (any colour type is converted to RGB, as PIL `.convert('RGB')`).
pub fn preprocess_image(
    img: &image::DynamicImage,
    rule: ResizeRule,
    patch: usize,
) -> Result<Normalised> {
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    preprocess_rgb(rgb.as_raw(), (h as usize, w as usize), rule, patch)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_offsets_follow_python_round() {
        // round(0.5)=0, round(1.5)=2, round(2.5)=2, round(6.5)=6.
        assert_eq!([1, 3, 5, 13, 4].map(round_half_even_half), [0, 2, 2, 6, 2]);
    }

    #[test]
    fn long_side_rule_matches_demo_arithmetic() {
        let r = ResizeRule::default();
        assert_eq!(r.target(480, 640), (480, 640));
        assert_eq!(r.target(1200, 1600), (768, 1024));
        assert_eq!(r.target(2000, 1001), (1024, 512)); // int(1001 * 1024 / 2000) = 512
        assert_eq!(ResizeRule::BENCHMARK.target(1200, 1600), (480, 640));
    }
}
