//! Keypoints from a DISK heatmap: strict-maximum NMS, score threshold and top-n (kornia 0.9 rules).
//!
//! * A pixel is a maximum if its logit is **strictly greater** than every other logit of its
//!   `k×k` window, which spans `(k−1)/2` pixels before and `k/2` after on each axis; pixels whose
//!   window leaves the image (the first `(k−1)/2` and last `k/2` rows/columns) are never maxima.
//! * It must also score strictly above the threshold.
//! * With more than `n` maxima, the `n` strongest are kept; maxima tied with the `n`-th score are
//!   taken in raster order until `n` are kept. Keypoints stay in raster order (row, then column).
//!
//! Keypoints are integer pixel positions; the score is the raw heatmap logit.

use std::cmp::Ordering;

/// Detected keypoints of one image, in raster order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detections {
    /// Raster index `y·width + x` of every keypoint.
    pub flat_index: Vec<usize>,
    /// Heatmap logit at each keypoint.
    pub scores: Vec<f32>,
}

/// Run NMS + threshold + top-n on a row-major `height×width` heatmap.
pub fn detect(
    heatmap: &[f32],
    width: usize,
    height: usize,
    window: usize,
    threshold: f32,
    max_keypoints: Option<usize>,
) -> Detections {
    debug_assert_eq!(heatmap.len(), width * height);
    let window = window.max(1);
    let before = (window - 1) / 2;
    let after = window / 2;
    let mut out = Detections::default();
    if width < window || height < window {
        return out;
    }
    // Separable running maximum (over the full window) to find candidates cheaply.
    let row_max = window_max_rows(heatmap, width, height, before, after);
    for y in before..height - after {
        for x in before..width - after {
            let v = heatmap[y * width + x];
            // NaN never passes.
            if v.partial_cmp(&threshold) != Some(Ordering::Greater) {
                continue;
            }
            // Column pass of the window maximum, computed on demand.
            let mut m = f32::NEG_INFINITY;
            for yy in y - before..=y + after {
                m = m.max(row_max[yy * width + x]);
            }
            if v < m {
                continue;
            }
            if is_strict_max(heatmap, width, x, y, before, after) {
                out.flat_index.push(y * width + x);
                out.scores.push(v);
            }
        }
    }
    if let Some(n) = max_keypoints {
        keep_strongest(&mut out, n);
    }
    out
}

/// For each pixel, the max over `[x−before, x+after]` (clipped) in its row.
fn window_max_rows(
    h: &[f32],
    width: usize,
    height: usize,
    before: usize,
    after: usize,
) -> Vec<f32> {
    let mut out = vec![f32::NEG_INFINITY; h.len()];
    for y in 0..height {
        let row = &h[y * width..(y + 1) * width];
        for x in 0..width {
            let lo = x.saturating_sub(before);
            let hi = (x + after).min(width - 1);
            out[y * width + x] = row[lo..=hi]
                .iter()
                .copied()
                .fold(f32::NEG_INFINITY, f32::max);
        }
    }
    out
}

fn is_strict_max(h: &[f32], width: usize, x: usize, y: usize, before: usize, after: usize) -> bool {
    let v = h[y * width + x];
    for yy in y - before..=y + after {
        for xx in x - before..=x + after {
            if (yy != y || xx != x) && v.partial_cmp(&h[yy * width + xx]) != Some(Ordering::Greater)
            {
                return false;
            }
        }
    }
    true
}

/// Keep the `n` highest scores (ties at the cut in raster order), preserving raster order.
fn keep_strongest(d: &mut Detections, n: usize) {
    if d.scores.len() <= n {
        return;
    }
    if n == 0 {
        d.scores.clear();
        d.flat_index.clear();
        return;
    }
    let mut sorted = d.scores.clone();
    // n-th largest value.
    sorted.select_nth_unstable_by(n - 1, |a, b| b.total_cmp(a));
    let cut = sorted[n - 1];
    let above = d.scores.iter().filter(|&&s| s > cut).count();
    let mut ties_left = n - above;
    let mut keep_idx = Vec::with_capacity(n);
    let mut keep_scores = Vec::with_capacity(n);
    for (&i, &s) in d.flat_index.iter().zip(d.scores.iter()) {
        let keep = if s > cut {
            true
        } else if s == cut && ties_left > 0 {
            ties_left -= 1;
            true
        } else {
            false
        };
        if keep {
            keep_idx.push(i);
            keep_scores.push(s);
        }
    }
    d.flat_index = keep_idx;
    d.scores = keep_scores;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strict_maxima_only_and_border_excluded() {
        // 7×7 map, window 3: a peak at (3,3), a plateau of two equal values at (1,5),(2,5),
        // and a big value on the border at (0,0) that must never be a keypoint.
        let (w, h) = (7, 7);
        let mut m = vec![0.0f32; w * h];
        m[3 * w + 3] = 5.0;
        m[5 * w + 1] = 4.0;
        m[5 * w + 2] = 4.0;
        m[0] = 9.0;
        let d = detect(&m, w, h, 3, 0.0, None);
        assert_eq!(d.flat_index, vec![3 * w + 3]);
        assert_eq!(d.scores, vec![5.0]);
    }

    #[test]
    fn threshold_is_strict_and_top_n_breaks_ties_in_raster_order() {
        let (w, h) = (9, 3);
        let mut m = vec![-1.0f32; w * h];
        for (x, s) in [(1usize, 2.0f32), (4, 3.0), (7, 2.0)] {
            m[w + x] = s;
        }
        assert_eq!(detect(&m, w, h, 3, 2.0, None).flat_index, vec![w + 4]);
        let d = detect(&m, w, h, 3, 0.0, Some(2));
        // 3.0 is kept, then one of the two tied 2.0 values: the first in raster order.
        assert_eq!(d.flat_index, vec![w + 1, w + 4]);
    }

    #[test]
    fn even_window_reaches_one_further_forward() {
        // k = 4 spans 1 before and 2 after: (x, y) = (1, 1) is a valid position on a 4×4 map,
        // (2, 2) is not (its window would need index 4).
        let (w, h) = (4, 4);
        let mut m = vec![0.0f32; w * h];
        m[w + 1] = 1.0;
        assert_eq!(detect(&m, w, h, 4, 0.0, None).flat_index, vec![w + 1]);
        let mut m = vec![0.0f32; w * h];
        m[2 * w + 2] = 1.0;
        assert!(detect(&m, w, h, 4, 0.0, None).flat_index.is_empty());
    }
}
