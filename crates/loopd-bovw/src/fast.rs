//! FAST-9/16 corner detection (Rosten & Drummond) with OpenCV's score and 3 × 3 non-maximum
//! suppression.
//!
//! A pixel `p` with intensity `I_p` is a corner for threshold `t` when 9 contiguous pixels of the
//! 16-pixel Bresenham circle of radius 3 are all brighter than `I_p + t` or all darker than
//! `I_p − t`. Its score is the largest `t` for which it still is a corner, minus one (OpenCV
//! `cornerScore<16>`): `max over 9-arcs of min over the arc of |I_p − I_c|` (one sign per arc) − 1.

use crate::GrayImage;

/// Circle offsets `(dx, dy)` in OpenCV's order (starting above the centre, clockwise in image
/// coordinates, `y` down).
pub const CIRCLE: [(isize, isize); 16] = [
    (0, 3),
    (1, 3),
    (2, 2),
    (3, 1),
    (3, 0),
    (3, -1),
    (2, -2),
    (1, -3),
    (0, -3),
    (-1, -3),
    (-2, -2),
    (-3, -1),
    (-3, 0),
    (-3, 1),
    (-2, 2),
    (-1, 3),
];

/// A FAST corner at integer pixel `(x, y)` with its score.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FastCorner {
    pub x: usize,
    pub y: usize,
    pub score: i32,
}

/// Whether a 16-bit ring mask has 9 contiguous set bits (cyclically).
#[inline]
fn has_arc9(mask: u32) -> bool {
    let m = mask | (mask << 16);
    let mut a = m;
    for s in 1..9 {
        a &= m >> s;
    }
    a & 0xFFFF != 0
}

/// Score of a pixel given its circle differences `d_c = I_c − I_p` (OpenCV cornerScore).
pub(crate) fn score_from_diffs(d: &[i32; 16]) -> i32 {
    let mut best = 0i32;
    for s in 0..16 {
        let mut min_pos = i32::MAX;
        let mut min_neg = i32::MAX;
        for j in 0..9 {
            let v = d[(s + j) % 16];
            min_pos = min_pos.min(v);
            min_neg = min_neg.min(-v);
        }
        best = best.max(min_pos).max(min_neg);
    }
    best - 1
}

/// All FAST corners with threshold `threshold` in the rectangle at least 3 pixels from the
/// border; with `nonmax` only those whose score is strictly greater than the score of each of
/// their 8 neighbours (non-corners count as 0).
pub fn detect(img: &GrayImage, threshold: u8, nonmax: bool) -> Vec<FastCorner> {
    let (w, h) = (img.width(), img.height());
    if w < 7 || h < 7 {
        return Vec::new();
    }
    let data = img.data();
    let t = threshold as i32;
    let offsets: Vec<isize> = CIRCLE
        .iter()
        .map(|&(dx, dy)| dy * w as isize + dx)
        .collect();
    let mut scores = vec![0i32; w * h];
    let mut corners = Vec::new();
    for y in 3..h - 3 {
        for x in 3..w - 3 {
            let c = y * w + x;
            let v = data[c] as i32;
            let px = |k: usize| data[(c as isize + offsets[k]) as usize] as i32;
            // Quick rejection: any 9-arc holds at least 2 of the compass pixels 0, 4, 8, 12.
            let (mut nb, mut nd) = (0, 0);
            for k in [0, 4, 8, 12] {
                let p = px(k);
                nb += (p > v + t) as i32;
                nd += (p < v - t) as i32;
            }
            if nb < 2 && nd < 2 {
                continue;
            }
            let mut bright = 0u32;
            let mut dark = 0u32;
            let mut d = [0i32; 16];
            for (k, dk) in d.iter_mut().enumerate() {
                let p = px(k);
                *dk = p - v;
                bright |= ((p > v + t) as u32) << k;
                dark |= ((p < v - t) as u32) << k;
            }
            if has_arc9(bright) || has_arc9(dark) {
                let s = score_from_diffs(&d);
                scores[c] = s;
                corners.push(FastCorner { x, y, score: s });
            }
        }
    }
    if !nonmax {
        return corners;
    }
    corners
        .into_iter()
        .filter(|k| {
            let c = k.y * w + k.x;
            let s = scores[c];
            [
                c - w - 1,
                c - w,
                c - w + 1,
                c - 1,
                c + 1,
                c + w - 1,
                c + w,
                c + w + 1,
            ]
            .iter()
            .all(|&n| s > scores[n])
        })
        .collect()
}
