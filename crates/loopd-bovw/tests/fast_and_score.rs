//! FAST against its definition, and DBoW2's L1 score against a transcription of DBoW2's code.

use loopd_bovw::fast::{CIRCLE, FastCorner, detect};
use loopd_bovw::{BowVector, GrayImage, l1_score};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The 16 pixels whose distance from the centre is within half a pixel of 3, in OpenCV's order:
/// from straight below in image rows (`(0, 3)`) around by decreasing angle `atan2(dy, dx)`.
fn bresenham_circle_of_radius_3() -> Vec<(isize, isize)> {
    let mut ring: Vec<(isize, isize)> = (-3..=3)
        .flat_map(|dx| (-3..=3).map(move |dy| (dx, dy)))
        .filter(|&(dx, dy)| ((dx * dx + dy * dy) as f64).sqrt().round() == 3.0)
        .collect();
    let turn = |&(dx, dy): &(isize, isize)| {
        (90.0 - (dy as f64).atan2(dx as f64).to_degrees()).rem_euclid(360.0)
    };
    ring.sort_by(|a, b| turn(a).total_cmp(&turn(b)));
    ring
}

#[test]
fn the_circle_is_the_bresenham_circle_of_radius_3_in_opencv_order() {
    assert_eq!(CIRCLE.to_vec(), bresenham_circle_of_radius_3());
}

/// The FAST-9 definition, literally: corner at threshold `t` iff some 9 cyclically contiguous
/// circle pixels are all > I_p + t or all < I_p − t; score = the largest such t (found by trying
/// every t), as OpenCV reports it.
fn naive_is_corner(img: &GrayImage, x: usize, y: usize, t: i32) -> bool {
    let v = img.get(x, y) as i32;
    let ring: Vec<i32> = CIRCLE
        .iter()
        .map(|&(dx, dy)| img.get((x as isize + dx) as usize, (y as isize + dy) as usize) as i32)
        .collect();
    (0..16).any(|s| {
        (0..9).all(|j| ring[(s + j) % 16] > v + t) || (0..9).all(|j| ring[(s + j) % 16] < v - t)
    })
}

fn naive_score(img: &GrayImage, x: usize, y: usize) -> i32 {
    (0..=255)
        .rev()
        .find(|&t| naive_is_corner(img, x, y, t))
        .unwrap_or(-1)
}

#[test]
fn fast_matches_its_definition_on_random_images() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for trial in 0..3 {
        let (w, h) = (48, 40);
        // Piecewise-constant blobs plus noise give plenty of corners.
        let data: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let base = if ((x / 6) + (y / 5) + trial) % 3 == 0 {
                    200
                } else {
                    60
                };
                (base + rng.random_range(0..30)) as u8
            })
            .collect();
        let img = GrayImage::new(w, h, data).unwrap();
        let t = 20;
        let got = detect(&img, t as u8, false);
        let mut want = Vec::new();
        for y in 3..h - 3 {
            for x in 3..w - 3 {
                if naive_is_corner(&img, x, y, t) {
                    want.push(FastCorner {
                        x,
                        y,
                        score: naive_score(&img, x, y),
                    });
                }
            }
        }
        assert!(want.len() > 20, "test image has too few corners");
        assert_eq!(got, want);
        // Non-max suppression keeps exactly the strict 3 × 3 maxima of the score map.
        let score_at = |x: usize, y: usize| {
            want.iter()
                .find(|c| c.x == x && c.y == y)
                .map_or(0, |c| c.score)
        };
        let nms: Vec<FastCorner> = want
            .iter()
            .copied()
            .filter(|c| {
                (-1isize..=1).all(|dy| {
                    (-1isize..=1).all(|dx| {
                        (dx == 0 && dy == 0)
                            || c.score
                                > score_at(
                                    (c.x as isize + dx) as usize,
                                    (c.y as isize + dy) as usize,
                                )
                    })
                })
            })
            .collect();
        assert_eq!(detect(&img, t as u8, true), nms);
    }
}

#[test]
fn fast_fires_at_the_corners_of_a_bright_square() {
    let (w, h) = (60, 60);
    let data: Vec<u8> = (0..w * h)
        .map(|i| {
            if (20..40).contains(&(i % w)) && (20..40).contains(&(i / w)) {
                220
            } else {
                30
            }
        })
        .collect();
    let img = GrayImage::new(w, h, data).unwrap();
    // Without non-max suppression: the corner pixels and their neighbours tie in score, so a
    // strict 3 × 3 maximum (OpenCV's rule) would drop them all on this synthetic image.
    let corners = detect(&img, 20, false);
    assert!(!corners.is_empty());
    let square = [(20.0, 20.0), (39.0, 20.0), (20.0, 39.0), (39.0, 39.0)];
    for c in &corners {
        let near = square
            .iter()
            .any(|&(x, y): &(f64, f64)| (c.x as f64 - x).hypot(c.y as f64 - y) <= 3.0);
        assert!(
            near,
            "corner at ({}, {}) is not near a square corner",
            c.x, c.y
        );
    }
    for &(x, y) in &square {
        assert!(
            corners
                .iter()
                .any(|c| (c.x as f64 - x).hypot(c.y as f64 - y) <= 3.0),
            "missed ({x}, {y})"
        );
    }
}

/// Transcription of DBoW2 `L1Scoring::score(v1, v2)` (ScoringObject.cpp): inputs are
/// L1-normalised sparse vectors sorted by word id; the loop visits common words only.
fn dbow2_l1_score(v1: &[(u32, f64)], v2: &[(u32, f64)]) -> f64 {
    let (mut i, mut j) = (0usize, 0usize);
    let mut score = 0.0;
    while i < v1.len() && j < v2.len() {
        let (vi, wi) = (v1[i].1, v2[j].1);
        if v1[i].0 == v2[j].0 {
            score += (vi - wi).abs() - vi.abs() - wi.abs();
            i += 1;
            j += 1;
        } else if v1[i].0 < v2[j].0 {
            // v1_it = v1.lower_bound(v2_it->first)
            while i < v1.len() && v1[i].0 < v2[j].0 {
                i += 1;
            }
        } else {
            while j < v2.len() && v2[j].0 < v1[i].0 {
                j += 1;
            }
        }
    }
    // ||v - w||_{L1} = 2 + Sum(|v_i - w_i| - |v_i| - |w_i|) for all i | v_i != 0 and w_i != 0
    -score / 2.0
}

#[test]
fn l1_score_equals_dbow2_transcription() {
    // Known vectors: v = (0.5, 0.3, 0.2) on words 1, 4, 7; w = (0.25, 0.25, 0.5) on words 1, 5, 7.
    let v = BowVector(vec![(1, 0.5), (4, 0.3), (7, 0.2)]);
    let w = BowVector(vec![(1, 0.25), (5, 0.25), (7, 0.5)]);
    // 1 − ½(|0.5−0.25| + 0.3 + 0.25 + |0.2−0.5|) = 1 − ½·1.1 = 0.45
    assert!((l1_score(&v, &w) - 0.45).abs() < 1e-15);
    assert!((dbow2_l1_score(&v.0, &w.0) - 0.45).abs() < 1e-15);
    assert!((l1_score(&v, &v) - 1.0).abs() < 1e-15);
    assert_eq!(l1_score(&v, &BowVector(vec![(2, 1.0)])), 0.0);
    // Random sparse vectors: l1_score normalises itself; DBoW2 expects normalised input.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..200 {
        let mut make = || {
            let n = rng.random_range(1..40);
            let pairs = (0..n)
                .map(|_| (rng.random_range(0..60u32), rng.random_range(0.01..3.0)))
                .collect();
            BowVector::from_pairs(pairs)
        };
        let (a, b) = (make(), make());
        let (mut an, mut bn) = (a.clone(), b.clone());
        an.normalize_l1();
        bn.normalize_l1();
        let ours = l1_score(&a, &b);
        let theirs = dbow2_l1_score(&an.0, &bn.0);
        assert!((ours - theirs).abs() < 1e-12, "{ours} vs {theirs}");
        assert!((-1e-12..=1.0 + 1e-12).contains(&ours), "{ours}");
    }
}
