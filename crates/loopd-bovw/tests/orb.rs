//! ORB on real images (Gardens Point, day_left): repeatability and matching under transforms
//! with known answers.

mod common;

use common::{gardens, rotate_about_centre, rotate_point, rotate90};
use loopd_bovw::{OrbExtractor, OrbFeatures, OrbParams, hamming};

fn orb() -> OrbExtractor {
    OrbExtractor::new(OrbParams::default()).unwrap()
}

/// Fraction of keypoints of `a` (mapped by `map`, kept when the mapped point lies at least
/// `margin` inside `w × h`) that have a keypoint of `b` on the same level within `tol` level-0
/// pixels scaled by the level's scale. Returns (repeatability, matched index pairs).
fn repeatability(
    a: &OrbFeatures,
    b: &OrbFeatures,
    map: impl Fn(f64, f64) -> (f64, f64),
    w: usize,
    h: usize,
    margin: f64,
    tol: f64,
) -> (f64, Vec<(usize, usize)>) {
    let mut considered = 0usize;
    let mut pairs = Vec::new();
    for (i, ka) in a.keypoints.iter().enumerate() {
        let (x, y) = map(ka.x as f64, ka.y as f64);
        if x < margin || y < margin || x > w as f64 - margin || y > h as f64 - margin {
            continue;
        }
        considered += 1;
        let scale = 1.2f64.powi(ka.octave as i32);
        let best = b
            .keypoints
            .iter()
            .enumerate()
            .filter(|(_, kb)| kb.octave == ka.octave)
            .map(|(j, kb)| {
                (
                    j,
                    ((kb.x as f64 - x).powi(2) + (kb.y as f64 - y).powi(2)).sqrt(),
                )
            })
            .min_by(|p, q| p.1.total_cmp(&q.1));
        if let Some((j, d)) = best
            && d <= tol * scale
        {
            pairs.push((i, j));
        }
    }
    (pairs.len() as f64 / considered.max(1) as f64, pairs)
}

/// Mutual nearest neighbours by Hamming distance, with distance ≤ `max_dist`.
fn mutual_matches(a: &OrbFeatures, b: &OrbFeatures, max_dist: u32) -> Vec<(usize, usize)> {
    let nn = |from: &OrbFeatures, to: &OrbFeatures| -> Vec<(usize, u32)> {
        from.descriptors
            .iter()
            .map(|d| {
                to.descriptors
                    .iter()
                    .enumerate()
                    .map(|(j, e)| (j, hamming(d, e)))
                    .min_by_key(|p| p.1)
                    .unwrap_or((usize::MAX, u32::MAX))
            })
            .collect()
    };
    let ab = nn(a, b);
    let ba = nn(b, a);
    ab.iter()
        .enumerate()
        .filter(|(i, (j, d))| *j != usize::MAX && ba[*j].0 == *i && *d <= max_dist)
        .map(|(i, (j, _))| (i, *j))
        .collect()
}

#[test]
fn default_extractor_gives_500_features_on_a_real_image() {
    let img = gardens("day_left", 10);
    let f = orb().detect_and_compute(&img);
    assert_eq!(f.keypoints.len(), f.descriptors.len());
    assert!(
        f.keypoints.len() >= 450 && f.keypoints.len() <= 500,
        "{}",
        f.keypoints.len()
    );
    // Several pyramid levels contribute, and no keypoint is within 31 px (level scale) of the border.
    let levels: std::collections::BTreeSet<usize> = f.keypoints.iter().map(|k| k.octave).collect();
    assert!(levels.len() >= 6, "{levels:?}");
    for k in &f.keypoints {
        let m = 30.0 * 1.2f32.powi(k.octave as i32);
        assert!(
            k.x >= m && k.y >= m && k.x <= img.width() as f32 - m && k.y <= img.height() as f32 - m
        );
        assert!((0.0..360.0).contains(&k.angle));
    }
}

#[test]
fn translation_repeatability_and_matching_recover_the_shift() {
    let full = gardens("day_left", 50);
    let (dx, dy) = (37usize, 23usize);
    let (w, h) = (full.width() - 40, full.height() - 30);
    let a = full.crop(0, 0, w, h).unwrap();
    let b = full.crop(dx, dy, w, h).unwrap();
    let (fa, fb) = (orb().detect_and_compute(&a), orb().detect_and_compute(&b));
    // A point (x, y) of `a` is at (x − dx, y − dy) in `b`.
    let map = |x: f64, y: f64| (x - dx as f64, y - dy as f64);
    let (rep, _) = repeatability(&fa, &fb, map, w, h, 50.0, 1.5);
    assert!(rep >= 0.7, "translation repeatability {rep:.3}");
    // Level-0 keypoints land exactly on the shifted pixel (integer shift, no resampling).
    let level0: Vec<_> = fa.keypoints.iter().filter(|k| k.octave == 0).collect();
    let exact = level0
        .iter()
        .filter(|k| {
            fb.keypoints
                .iter()
                .any(|q| q.octave == 0 && q.x == k.x - dx as f32 && q.y == k.y - dy as f32)
        })
        .count();
    let inside = level0
        .iter()
        .filter(|k| {
            k.x > dx as f32 + 40.0
                && k.y > dy as f32 + 40.0
                && k.x < w as f32 - 40.0
                && k.y < h as f32 - 40.0
        })
        .count();
    assert!(
        exact as f64 >= 0.8 * inside as f64,
        "level-0 exact {exact} of {inside}"
    );
    // Hamming matching recovers the shift: median displacement equals (dx, dy) and most
    // matches agree with it within 2 px.
    let m = mutual_matches(&fa, &fb, 64);
    assert!(m.len() >= 150, "only {} mutual matches", m.len());
    let mut ddx: Vec<f32> = m
        .iter()
        .map(|&(i, j)| fa.keypoints[i].x - fb.keypoints[j].x)
        .collect();
    let mut ddy: Vec<f32> = m
        .iter()
        .map(|&(i, j)| fa.keypoints[i].y - fb.keypoints[j].y)
        .collect();
    ddx.sort_by(f32::total_cmp);
    ddy.sort_by(f32::total_cmp);
    let (mx, my) = (ddx[ddx.len() / 2], ddy[ddy.len() / 2]);
    assert!(
        (mx - dx as f32).abs() <= 0.5 && (my - dy as f32).abs() <= 0.5,
        "median shift ({mx}, {my})"
    );
    let inliers = m
        .iter()
        .filter(|&&(i, j)| {
            let ex = fa.keypoints[i].x - fb.keypoints[j].x - dx as f32;
            let ey = fa.keypoints[i].y - fb.keypoints[j].y - dy as f32;
            (ex * ex + ey * ey).sqrt() <= 2.0
        })
        .count();
    assert!(
        inliers as f64 >= 0.8 * m.len() as f64,
        "{inliers} of {} matches agree with the shift",
        m.len()
    );
}

#[test]
fn rotation_by_90_degrees_keeps_keypoints_angles_and_descriptors() {
    let a = gardens("day_left", 120);
    let b = rotate90(&a);
    let (fa, fb) = (orb().detect_and_compute(&a), orb().detect_and_compute(&b));
    let hh = a.height() as f64;
    let map = |x: f64, y: f64| (hh - 1.0 - y, x);
    let (rep, pairs) = repeatability(&fa, &fb, map, b.width(), b.height(), 50.0, 1.5);
    assert!(rep >= 0.6, "90° repeatability {rep:.3}");
    // Orientation turns by +90° and the steered descriptors stay close.
    let mut angle_err: Vec<f32> = Vec::new();
    let mut dists: Vec<u32> = Vec::new();
    for &(i, j) in &pairs {
        let d = (fb.keypoints[j].angle - fa.keypoints[i].angle - 90.0).rem_euclid(360.0);
        angle_err.push(d.min(360.0 - d));
        dists.push(hamming(&fa.descriptors[i], &fb.descriptors[j]));
    }
    angle_err.sort_by(f32::total_cmp);
    dists.sort();
    let med_angle = angle_err[angle_err.len() / 2];
    let med_dist = dists[dists.len() / 2];
    assert!(med_angle < 3.0, "median angle error {med_angle}°");
    assert!(
        med_dist <= 25,
        "median Hamming distance of repeated keypoints {med_dist}"
    );
    // Unrelated keypoints are ~128 bits apart: the small distance is not an accident.
    let random_med = {
        let mut v: Vec<u32> = (0..200)
            .map(|t| {
                hamming(
                    &fa.descriptors[t],
                    &fb.descriptors[(t * 7 + 13) % fb.descriptors.len()],
                )
            })
            .collect();
        v.sort();
        v[v.len() / 2]
    };
    assert!(random_med >= 90, "random-pair median {random_med}");
}

#[test]
fn rotation_by_30_degrees_repeatable_and_matchable() {
    let a = gardens("day_left", 120);
    let b = rotate_about_centre(&a, 30.0);
    let (fa, fb) = (orb().detect_and_compute(&a), orb().detect_and_compute(&b));
    let (w, h) = (a.width(), a.height());
    // Keep only points whose mapped position lies well inside the rotated image's valid area
    // (the corners of `b` are black).
    let map = |x: f64, y: f64| {
        let (u, v) = rotate_point(w, h, 30.0, x, y);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        if (x - cx).hypot(y - cy) > 0.45 * h as f64 {
            (-1e9, -1e9)
        } else {
            (u, v)
        }
    };
    // OpenCV 5.1 ORB under the same warp and rule: repeatability 0.372 (145 points), 220 of 231
    // (ours, measured: 0.370 and 219 of 228)
    // mutual matches good (tools/reference/bovw/orb_rotation_reference.py).
    let (rep, _) = repeatability(&fa, &fb, map, w, h, 40.0, 2.0);
    eprintln!("30° repeatability {rep:.3}");
    assert!(rep >= 0.3, "30° repeatability {rep:.3} (OpenCV: 0.372)");
    let m = mutual_matches(&fa, &fb, 64);
    let good = m
        .iter()
        .filter(|&&(i, j)| {
            let (u, v) = rotate_point(
                w,
                h,
                30.0,
                fa.keypoints[i].x as f64,
                fa.keypoints[i].y as f64,
            );
            (u - fb.keypoints[j].x as f64).hypot(v - fb.keypoints[j].y as f64)
                <= 3.0 * 1.2f64.powi(fa.keypoints[i].octave as i32)
        })
        .count();
    eprintln!(
        "30°: {good} of {} mutual matches agree with the rotation",
        m.len()
    );
    assert!(
        good >= 150,
        "{good} of {} matches agree with the rotation",
        m.len()
    );
    assert!(
        good as f64 >= 0.9 * m.len() as f64,
        "{good} of {} matches agree with the rotation",
        m.len()
    );
}
