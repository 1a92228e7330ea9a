//! ORB against OpenCV 5.1 `cv2.ORB_create()` on real images (fixture made by
//! `tools/reference/bovw/orb_opencv.py`). JPEG decoders differ (libjpeg-turbo vs the `image`
//! crate's), so pixels may differ by a grey level here and there; tolerances say how much.

mod common;

use common::shared_data;
use loopd_bovw::{GrayImage, OrbExtractor, OrbParams, hamming};

struct CvImage {
    path: String,
    keypoints: Vec<[f64; 6]>,
    descriptors: Vec<[u8; 32]>,
}

fn fixture() -> Vec<CvImage> {
    let text = include_str!("fixtures/orb_opencv.json");
    let v: serde_json::Value = serde_json::from_str(text).unwrap();
    v["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|im| CvImage {
            path: im["path"].as_str().unwrap().to_string(),
            keypoints: im["keypoints"]
                .as_array()
                .unwrap()
                .iter()
                .map(|k| {
                    let a = k.as_array().unwrap();
                    std::array::from_fn(|i| a[i].as_f64().unwrap())
                })
                .collect(),
            descriptors: im["descriptors"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| {
                    let s = d.as_str().unwrap();
                    std::array::from_fn(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).unwrap())
                })
                .collect(),
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn angle_harris_and_descriptor_match_opencv_at_its_level0_keypoints() {
    let orb = OrbExtractor::new(OrbParams::default()).unwrap();
    for cv in fixture() {
        let img = GrayImage::open(&shared_data().join(&cv.path)).unwrap();
        let (mut angle_err, mut resp_err, mut dist) = (Vec::new(), Vec::new(), Vec::new());
        for (k, d) in cv.keypoints.iter().zip(&cv.descriptors) {
            if k[2] != 0.0 {
                continue;
            }
            let (x, y) = (k[0] as usize, k[1] as usize);
            let (angle, response) = orb.measure(&img, x, y).unwrap();
            let da = (angle as f64 - k[3]).rem_euclid(360.0);
            angle_err.push(da.min(360.0 - da));
            resp_err.push((response as f64 - k[4]).abs() / k[4].abs());
            let mine = orb.describe_at(&img, &[(x, y, k[3] as f32)]).unwrap()[0];
            dist.push(hamming(&mine, d) as f64);
        }
        let (ma, mr, md) = (
            median(angle_err.clone()),
            median(resp_err),
            median(dist.clone()),
        );
        let mean_d = dist.iter().sum::<f64>() / dist.len() as f64;
        eprintln!(
            "{}: {} level-0 points, median |Δangle| {ma:.3}°, median rel |ΔHarris| {mr:.2e}, Hamming median {md} mean {mean_d:.2}",
            cv.path,
            dist.len()
        );
        // Measured: |Δangle| 0.006–0.007°, Harris 2e-5–6e-4, Hamming median 0, mean ≤ 0.12.
        assert!(ma < 0.1, "{}: median angle error {ma}°", cv.path);
        assert!(mr < 5e-3, "{}: median Harris relative error {mr}", cv.path);
        assert!(
            md <= 1.0 && mean_d <= 2.0,
            "{}: descriptor Hamming median {md}, mean {mean_d}",
            cv.path
        );
    }
}

#[test]
fn detected_keypoints_overlap_opencv() {
    let orb = OrbExtractor::new(OrbParams::default()).unwrap();
    for cv in fixture() {
        let img = GrayImage::open(&shared_data().join(&cv.path)).unwrap();
        let f = orb.detect_and_compute(&img);
        assert_eq!(f.keypoints.len(), cv.keypoints.len(), "{}", cv.path);
        // Per level the budget is the same; count OpenCV keypoints that we also detect
        // (same level, within 1.5 level pixels), and compare their descriptors.
        let (mut found, mut found0, mut n0) = (0usize, 0usize, 0usize);
        let mut dists = Vec::new();
        for (k, d) in cv.keypoints.iter().zip(&cv.descriptors) {
            let level = k[2] as usize;
            let tol = 1.5 * 1.2f64.powi(level as i32);
            let best = f
                .keypoints
                .iter()
                .enumerate()
                .filter(|(_, m)| m.octave == level)
                .map(|(j, m)| (j, (m.x as f64 - k[0]).hypot(m.y as f64 - k[1])))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if level == 0 {
                n0 += 1;
            }
            if let Some((j, e)) = best
                && e <= tol
            {
                found += 1;
                if level == 0 {
                    found0 += 1;
                }
                dists.push(hamming(&f.descriptors[j], d) as f64);
            }
        }
        let all = found as f64 / cv.keypoints.len() as f64;
        let lvl0 = found0 as f64 / n0 as f64;
        let md = median(dists);
        eprintln!(
            "{}: {found}/{} OpenCV keypoints re-detected ({:.1} %), level 0 {found0}/{n0}, descriptor Hamming median {md}",
            cv.path,
            cv.keypoints.len(),
            100.0 * all
        );
        // Measured: 97.4 % and 98.4 % overall, level 0 108/109 and 109/109, Hamming median 0.
        assert!(lvl0 >= 0.95, "{}: level-0 overlap {lvl0:.3}", cv.path);
        assert!(all >= 0.9, "{}: overall overlap {all:.3}", cv.path);
        assert!(
            md <= 2.0,
            "{}: Hamming median of re-detected keypoints {md}",
            cv.path
        );
    }
}
