//! Patch selection: M high-gradient locations spread over the image.
//!
//! The image is split into a grid of about M cells with the image's aspect ratio; in each cell the
//! pixel of largest gradient magnitude |∂x I| + |∂y I| (on the half-resolution level, scored with
//! a random factor in [0.75, 1.25) so seeds differ, as DPVO's RANDOM centroid strategy does) is a
//! candidate. The M best candidates are taken, then second-best ones if cells run short.

use rand::Rng;

use super::image::{ImageF32, from_level};

/// Border kept free of patch centres (full-res px), so coarse templates stay inside.
pub const BORDER_PX: f32 = 20.0;

/// Select `m` patch centres (full-res px) in `level1` (half-res image); `valid` is the full-res
/// validity mask of width `full_w`.
pub fn select(
    level1: &ImageF32,
    valid: &[bool],
    full_w: usize,
    m: usize,
    rng: &mut impl Rng,
) -> Vec<[f32; 2]> {
    let (w, h) = (level1.width, level1.height);
    let nx = ((m as f64 * w as f64 / h as f64).sqrt().round() as usize).max(1);
    let ny = m.div_ceil(nx).max(1);
    let b = (BORDER_PX / 2.0).ceil() as usize + 1;
    let full_h = valid.len() / full_w.max(1);
    let ok = |u: f32, v: f32| {
        let probe = |du: f32, dv: f32| {
            let (x, y) = ((u + du).round() as isize, (v + dv).round() as isize);
            x >= 0
                && y >= 0
                && (x as usize) < full_w
                && (y as usize) < full_h
                && valid[y as usize * full_w + x as usize]
        };
        probe(0.0, 0.0)
            && probe(-16.0, -16.0)
            && probe(16.0, -16.0)
            && probe(-16.0, 16.0)
            && probe(16.0, 16.0)
    };
    let mut first = Vec::new();
    let mut second = Vec::new();
    for cy in 0..ny {
        for cx in 0..nx {
            let (x0, x1) = ((cx * w / nx).max(b), ((cx + 1) * w / nx).min(w - b));
            let (y0, y1) = ((cy * h / ny).max(b), ((cy + 1) * h / ny).min(h - b));
            let mut best = [(0.0f32, 0usize, 0usize); 2];
            for y in y0..y1 {
                for x in x0..x1 {
                    let g = (level1.get(x + 1, y) - level1.get(x - 1, y)).abs()
                        + (level1.get(x, y + 1) - level1.get(x, y - 1)).abs();
                    let s = g * rng.random_range(0.75f32..1.25);
                    if s > best[0].0 {
                        // Keep the runner-up away from the best (≥ 4 half-res px).
                        if (best[0].1 as isize - x as isize).abs()
                            + (best[0].2 as isize - y as isize).abs()
                            >= 4
                        {
                            best[1] = best[0];
                        }
                        best[0] = (s, x, y);
                    } else if s > best[1].0
                        && (best[0].1 as isize - x as isize).abs()
                            + (best[0].2 as isize - y as isize).abs()
                            >= 4
                    {
                        best[1] = (s, x, y);
                    }
                }
            }
            for (slot, list) in best.iter().zip([&mut first, &mut second]) {
                let (u, v) = (from_level(slot.1 as f32, 1), from_level(slot.2 as f32, 1));
                if slot.0 > 0.0 && ok(u, v) {
                    list.push((slot.0, [u, v]));
                }
            }
        }
    }
    first.sort_by(|a, b| b.0.total_cmp(&a.0));
    second.sort_by(|a, b| b.0.total_cmp(&a.0));
    first
        .into_iter()
        .chain(second)
        .take(m)
        .map(|(_, p)| p)
        .collect()
}
