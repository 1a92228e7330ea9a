//! How often the pipeline's geometric verification accepts a *true* revisit of TUM fr1_rpy, and
//! what stops it when it does not: the recall of verification alone, apart from retrieval.
//!
//! Pairs come from the dataset's `revisit_pairs.txt` (ground-truth camera centres < 0.10 m and
//! relative rotation < 10°), restricted to frames on a keyframe grid (`STEP`, default 8) at least
//! `MIN_GAP` frames apart (default 200). Each keyframe is lifted with its grid neighbours (±STEP)
//! using ground-truth poses, or TUM's depth where it exists (`DEPTH=1`, the first 170 frames),
//! exactly as `loopd::pipeline::verify` does, then verified with the default parameters.
//!
//! `cargo run --release --example verify_recall -- [PAIRS]` (default 8 pairs, spread along the
//! list). Environment: `STEP`, `MIN_GAP`, `DEPTH`, `SIDE` (DISK long side, 0 = full res),
//! `MATCH_ALL=1` (`match_all_keypoints`), `GATE` (px), `FEATURES` (`disk`, the default, with
//! DPV-SLAM's detector settings and LightGlue, or `xfeat` with XFeat's and LighterGlue),
//! `LOOPD_SHARED`.
use std::collections::HashMap;
use std::path::Path;

use loopd::loops::verify::{
    HostDepth, LiftedView, PairMatcher, Triplet, VerifyParams, lift, verify_lifted,
};
use loopd_features::{
    DetectorConfig, Device, Extractor, FeatureKind, FeatureSet, LightGlue, LightGlueConfig,
    MatchInput, ModelsDir, RgbF32,
};
use loopd_geometry::SE3;
use loopd_geometry::triangulate::Pinhole;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

struct G<'a>(&'a LightGlue, LightGlueConfig);
impl PairMatcher for G<'_> {
    fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> loopd::Result<Vec<[u32; 2]>> {
        Ok(self
            .0
            .match_features(a, b, &self.1)
            .map_err(|e| loopd::Error::Internal(e.to_string()))?
            .pairs)
    }
}

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(d)
}

const FX: f64 = 517.306408;
const FY: f64 = 516.469215;
const CX: f64 = 318.643040;
const CY: f64 = 255.313989;
const DIST: [f64; 5] = [0.262383, -0.953104, -0.005358, 0.002628, 1.163314];

fn main() {
    let n_pairs: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(8);
    let step: usize = env("STEP", 8);
    let min_gap: usize = env("MIN_GAP", 200);
    let side: u32 = env("SIDE", 0);
    let use_depth = env("DEPTH", 0) == 1;
    let shared = std::env::var("LOOPD_SHARED").unwrap_or_else(|_| "../shared".into());
    let root = Path::new(&shared).join("data/tum_fr1_rpy");
    let rows: Vec<Vec<String>> = std::fs::read_to_string(root.join("frame_poses_nearest_gt.txt"))
        .expect("frame_poses_nearest_gt.txt")
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().map(String::from).collect())
        .collect();
    let depth_of: HashMap<String, String> = std::fs::read_to_string(root.join("associations.txt"))
        .expect("associations.txt")
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f.len() == 4).then(|| (f[0].to_string(), f[3].to_string()))
        })
        .collect();
    let mut pairs: Vec<(usize, usize)> = std::fs::read_to_string(root.join("revisit_pairs.txt"))
        .expect("revisit_pairs.txt")
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let f: Vec<usize> = l
                .split_whitespace()
                .take(2)
                .filter_map(|x| x.parse().ok())
                .collect();
            (f.len() == 2).then(|| (f[0], f[1]))
        })
        .filter(|&(i, j)| {
            j < env("MAX_J", usize::MAX)
                && i % step == 0
                && j % step == 0
                && j - i >= min_gap
                && i >= 2 * step
                && j + 2 * step < rows.len()
        })
        .collect();
    if env("NEG", 0) == 1 {
        // Negatives instead: grid pairs whose ground-truth views differ by more than 40°.
        let q = |k: usize| {
            let v: Vec<f64> = rows[k][7..11].iter().map(|x| x.parse().unwrap()).collect();
            UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[0], v[1], v[2]))
        };
        pairs = (2 * step..rows.len() - 2 * step)
            .step_by(step)
            .flat_map(|i| {
                (i + min_gap..rows.len() - 2 * step)
                    .step_by(step)
                    .map(move |j| (i, j))
            })
            .filter(|&(i, j)| j % step == 0 && q(i).angle_to(&q(j)).to_degrees() > 40.0)
            .collect();
    }
    pairs.sort();
    pairs.dedup();
    let total = pairs.len();
    let picked: Vec<(usize, usize)> = (0..n_pairs.min(total))
        .map(|k| pairs[k * total / n_pairs.min(total).max(1)])
        .collect();
    println!(
        "{total} true revisit pairs on the {step}-frame grid with gap >= {min_gap}; verifying {}",
        picked.len()
    );

    let dev = Device::flex();
    let dir = ModelsDir::resolve(None);
    let kind = match std::env::var("FEATURES").as_deref() {
        Ok("xfeat") => FeatureKind::Xfeat,
        _ => FeatureKind::Disk,
    };
    let (extractor, detector) = (
        Extractor::from_models_dir(kind, &dir, &dev).expect("weights (tools/fetch-models.sh)"),
        match kind {
            FeatureKind::Disk => DetectorConfig::dpv_slam(),
            FeatureKind::Xfeat => DetectorConfig::xfeat(),
        },
    );
    let glue = kind.matcher(&dir, &dev).expect("matcher weights");
    let cam = Pinhole {
        fx: FX,
        fy: FY,
        cx: CX,
        cy: CY,
    };
    let pose = |k: usize| {
        let v: Vec<f64> = rows[k][4..11].iter().map(|x| x.parse().unwrap()).collect();
        SE3::from_parts(
            UnitQuaternion::from_quaternion(Quaternion::new(v[6], v[3], v[4], v[5])),
            Vector3::new(v[0], v[1], v[2]),
        )
    };
    let mut cache: HashMap<usize, FeatureSet> = HashMap::new();
    let mut feats = |k: usize| -> FeatureSet {
        cache
            .entry(k)
            .or_insert_with(|| {
                let img = image::open(root.join("rgb").join(format!("{}.jpg", rows[k][1])))
                    .expect("image")
                    .to_rgb8();
                let (w, h) = (img.width(), img.height());
                let small = if side > 0 && side < w.max(h) {
                    image::imageops::resize(
                        &img,
                        side,
                        side * h / w,
                        image::imageops::FilterType::Triangle,
                    )
                } else {
                    img
                };
                let s = w as f32 / small.width() as f32;
                let mut f = extractor
                    .extract(&RgbF32::from_rgb8(&small), &detector)
                    .expect("DISK");
                for p in &mut f.keypoints {
                    let (u, v) = loopd_geometry::Camera {
                        distortion: DIST.to_vec(),
                        ..loopd_geometry::Camera::pinhole(FX, FY, CX, CY, w, h)
                    }
                    .undistort_pixel(
                        ((p[0] + 0.5) * s - 0.5) as f64,
                        ((p[1] + 0.5) * s - 0.5) as f64,
                    );
                    *p = [u as f32, v as f32];
                }
                f.image_width = w;
                f.image_height = h;
                f
            })
            .clone()
    };
    let depth = |k: usize| -> HostDepth {
        if !use_depth {
            return HostDepth::None;
        }
        let Some(file) = depth_of.get(&rows[k][1]) else {
            return HostDepth::None;
        };
        let img = image::open(root.join(file)).expect("depth").to_luma16();
        HostDepth::Dense {
            width: img.width() as usize,
            height: img.height() as usize,
            depth: img.pixels().map(|p| p.0[0] as f32 / 5000.0).collect(),
            distortion: loopd_geometry::Distortion::from_coefficients(&DIST),
        }
    };
    let m = G(&glue, kind.matcher_defaults());
    let p = VerifyParams {
        match_all_keypoints: env("MATCH_ALL", 0) == 1,
        neighbours: env("NEIGH", 1),
        inlier_px: env("INLIER_PX", 0.0),
        refine_px: env("REFINE_PX", 0.0),
        inlier_ratio: env("RATIO", VerifyParams::default().inlier_ratio),
        max_reprojection_px: env("GATE", VerifyParams::default().max_reprojection_px),
        ..VerifyParams::default()
    };
    if env("TRI_CHECK", 0) == 1 {
        // Triangulated depth against TUM's depth image, for keyframes that have one.
        for k in (2 * step..168).step_by(step * 4) {
            let host = feats(k);
            let nb: Vec<(FeatureSet, SE3)> = (1..=p.neighbours)
                .flat_map(|d| [k.checked_sub(d * step), Some(k + d * step)])
                .flatten()
                .map(|n| (feats(n), pose(n)))
                .collect();
            let mk = |d: HostDepth| Triplet {
                host: &host,
                world_from_host: pose(k),
                neighbours: nb.iter().map(|(f, p)| (f, *p)).collect(),
                depth: d,
                camera: cam,
            };
            let tri = lift(&mk(HostDepth::None), &m, &p).expect("lift");
            let HostDepth::Dense {
                width,
                height,
                depth: dimg,
                distortion,
            } = depth(k)
            else {
                continue;
            };
            let reference = lift(
                &mk(HostDepth::Dense {
                    width,
                    height,
                    depth: dimg,
                    distortion,
                }),
                &m,
                &p,
            )
            .expect("lift");
            let zref: HashMap<u32, f64> = reference
                .keypoints
                .iter()
                .zip(&reference.points)
                .map(|(k, p)| (*k, p.z))
                .collect();
            let mut ratio: Vec<f64> = tri
                .keypoints
                .iter()
                .zip(&tri.points)
                .filter_map(|(k, p)| zref.get(k).map(|z| p.z / z))
                .collect();
            ratio.sort_by(f64::total_cmp);
            println!(
                "   z/z_depth median {:.3}",
                ratio.get(ratio.len() / 2).copied().unwrap_or(f64::NAN)
            );
            let mut rel: Vec<f64> = tri
                .keypoints
                .iter()
                .zip(&tri.points)
                .filter_map(|(k, p)| zref.get(k).map(|z| (p.z / z - 1.0).abs()))
                .collect();
            rel.sort_by(f64::total_cmp);
            let q = |f: f64| {
                rel.get((rel.len() as f64 * f) as usize)
                    .copied()
                    .unwrap_or(f64::NAN)
            };
            println!(
                "frame {k}: {} triangulated, {} with sensor depth; |z/z_depth - 1| median {:.3}, p25 {:.3}, p75 {:.3}",
                tri.points.len(),
                rel.len(),
                q(0.5),
                q(0.25),
                q(0.75)
            );
        }
        return;
    }
    let mut accepted = 0;
    println!("i j | lifted i, j | raw i-j matches | 3-D pairs | inliers | verdict");
    for &(i, j) in &picked {
        let lifted = |k: usize, f: &mut dyn FnMut(usize) -> FeatureSet| {
            let host = f(k);
            let nb: Vec<(FeatureSet, SE3)> = (1..=p.neighbours)
                .flat_map(|d| [k.checked_sub(d * step), Some(k + d * step)])
                .flatten()
                .filter(|&n| n < rows.len())
                .map(|n| (f(n), pose(n)))
                .collect();
            let t = Triplet {
                host: &host,
                world_from_host: pose(k),
                neighbours: nb.iter().map(|(f, p)| (f, *p)).collect(),
                depth: depth(k),
                camera: cam,
            };
            (lift(&t, &m, &p).expect("lift"), host)
        };
        let (li, fi) = lifted(i, &mut feats);
        let (lj, fj) = lifted(j, &mut feats);
        let raw = m.pairs((&fi).into(), (&fj).into()).expect("match").len();
        let view = |features, lifted| LiftedView {
            features,
            lifted,
            camera: &cam,
        };
        let v = verify_lifted(view(&fi, &li), view(&fj, &lj), &m, &p).expect("verify");
        accepted += v.accepted as usize;
        // The ground-truth model's support on the 3-D pairs (all keypoints matched, both lifted).
        let gt = pose(j).inverse().compose(&pose(i));
        let pos = |l: &loopd::loops::verify::LiftedPoints| {
            l.keypoints
                .iter()
                .enumerate()
                .map(|(n, k)| (*k, n))
                .collect::<HashMap<u32, usize>>()
        };
        let (pi, pj) = (pos(&li), pos(&lj));
        let mut errs: Vec<(f64, f64)> = Vec::new();
        for [a, b] in m.pairs((&fi).into(), (&fj).into()).expect("match") {
            if let (Some(&x), Some(&y)) = (pi.get(&a), pj.get(&b)) {
                let q = gt.act(&li.points[x]);
                let t = lj.points[y];
                let px = ((FX * (q.x / q.z - t.x / t.z)).powi(2)
                    + (FY * (q.y / q.z - t.y / t.z)).powi(2))
                .sqrt();
                errs.push((px, (q - t).norm() / t.norm()));
            }
        }
        let n = errs.len();
        let px4 = errs.iter().filter(|e| e.0 < 4.0).count();
        let rel = errs.iter().filter(|e| e.1 < 0.1).count();
        let mut pxs: Vec<f64> = errs.iter().map(|e| e.0).collect();
        pxs.sort_by(f64::total_cmp);
        println!(
            "   ground truth model on {n} pairs: {px4} within 4 px, {rel} within 10% range; median {:.1} px",
            pxs.get(n / 2).copied().unwrap_or(f64::NAN)
        );
        println!(
            "{i} {j} | {} {} | {raw} | {} | {} | {}",
            v.lifted.0,
            v.lifted.1,
            v.pairs,
            v.inliers,
            if v.accepted { "accepted" } else { &v.reason }
        );
    }
    println!("accepted {accepted} of {}", picked.len());
}
