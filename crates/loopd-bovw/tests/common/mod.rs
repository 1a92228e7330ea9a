//! Shared helpers: locating `shared/data` and geometric image transforms with known answers.
#![allow(dead_code)]

use std::path::PathBuf;

use loopd_bovw::GrayImage;

/// `$LOOPD_SHARED/data`, else the first `shared/data` found walking up from this crate.
pub fn shared_data() -> PathBuf {
    if let Ok(s) = std::env::var("LOOPD_SHARED") {
        return PathBuf::from(s).join("data");
    }
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let cand = dir.join("shared/data");
        if cand.is_dir() {
            return cand;
        }
        assert!(
            dir.pop(),
            "shared/data not found above {}; set LOOPD_SHARED",
            env!("CARGO_MANIFEST_DIR")
        );
    }
}

pub fn gardens(traversal: &str, index: usize) -> GrayImage {
    let p = shared_data().join(format!(
        "gardens_point_walking/{traversal}/Image{index:03}.jpg"
    ));
    GrayImage::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

pub fn tum_frames(step: usize, count: usize) -> Vec<PathBuf> {
    let dir = shared_data().join("tum_fr1_rpy/rgb");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v.into_iter().step_by(step).take(count).collect()
}

/// Exact 90° rotation: `out(x', y') = in(x, y)` with `x' = H − 1 − y`, `y' = x`.
/// A direction at angle θ (from +x towards +y) maps to θ + 90°.
pub fn rotate90(img: &GrayImage) -> GrayImage {
    let (w, h) = (img.width(), img.height());
    let mut data = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (xr, yr) = (h - 1 - y, x);
            data[yr * h + xr] = img.get(x, y);
        }
    }
    GrayImage::new(h, w, data).unwrap()
}

/// Rotation by `deg` about the image centre `c`, bilinear: `out(p) = in(c + R(−θ)(p − c))`, so
/// a point `p` of the input lands at `c + R(θ)(p − c)`. Outside pixels are 0.
pub fn rotate_about_centre(img: &GrayImage, deg: f64) -> GrayImage {
    let (w, h) = (img.width(), img.height());
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (s, c) = deg.to_radians().sin_cos();
    let mut data = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            let sx = cx + c * dx + s * dy;
            let sy = cy - s * dx + c * dy;
            if sx < 0.0 || sy < 0.0 || sx > (w - 1) as f64 || sy > (h - 1) as f64 {
                continue;
            }
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
            let v = img.get(x0, y0) as f64 * (1.0 - fx) * (1.0 - fy)
                + img.get(x1, y0) as f64 * fx * (1.0 - fy)
                + img.get(x0, y1) as f64 * (1.0 - fx) * fy
                + img.get(x1, y1) as f64 * fx * fy;
            data[y * w + x] = (v + 0.5) as u8;
        }
    }
    GrayImage::new(w, h, data).unwrap()
}

/// Where `rotate_about_centre(img, deg)` sends the input point `(x, y)`.
pub fn rotate_point(w: usize, h: usize, deg: f64, x: f64, y: f64) -> (f64, f64) {
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (s, c) = deg.to_radians().sin_cos();
    let (dx, dy) = (x - cx, y - cy);
    (cx + c * dx - s * dy, cy + s * dx + c * dy)
}
