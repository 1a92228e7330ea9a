//! Lift one TUM fr1_rpy keyframe with its two neighbours, as the pipeline's verification does,
//! and print how many keypoints triangulate and why the others do not (the numbers behind the
//! `[pipeline.verification]` defaults in deploy/loopd.toml).
//!
//! `cargo run --release --example lift_debug -- STEP START SIDE` lifts frame START with frames
//! START±STEP, DISK at SIDE px on the long side. Environment: `FRAMES=a,b,c` (explicit frames),
//! `POSES=file.tum` (poses instead of the ground truth, nearest timestamp), `GATE` (px, default
//! 2), `MINOBS` (neighbours per point, default 2), `LOOPD_SHARED` (the shared folder).
use loopd::loops::verify::{HostDepth, PairMatcher, Triplet, VerifyParams, lift};
use loopd_features::{
    Device, Disk, DiskConfig, LightGlue, LightGlueConfig, MatchInput, ModelsDir, RgbF32,
};
use loopd_geometry::SE3;
use loopd_geometry::triangulate::{Pinhole, TriangulationParams, triangulate_hosted};
use nalgebra::{Quaternion, UnitQuaternion, Vector2, Vector3};

struct G<'a>(&'a LightGlue);
impl PairMatcher for G<'_> {
    fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> loopd::Result<Vec<[u32; 2]>> {
        Ok(self
            .0
            .match_features(a, b, &LightGlueConfig::default())
            .unwrap()
            .pairs)
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let step: usize = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(8);
    let start: usize = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(400);
    let side: u32 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(320);
    let shared = std::env::var("LOOPD_SHARED").unwrap_or_else(|_| "../shared".into());
    let root = std::path::Path::new(&shared).join("data/tum_fr1_rpy");
    let text = std::fs::read_to_string(root.join("frame_poses_nearest_gt.txt")).unwrap();
    let rows: Vec<Vec<String>> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().map(String::from).collect())
        .collect();
    let dev = Device::flex();
    let dir = ModelsDir::resolve(None);
    let disk = Disk::from_models_dir(&dir, &dev).unwrap();
    let glue = LightGlue::from_models_dir(&dir, &dev).unwrap();
    let (fx, fy, cx, cy) = (517.306408, 516.469215, 318.643040, 255.313989);
    let dist = [0.262383, -0.953104, -0.005358, 0.002628, 1.163314];
    let mut feats = Vec::new();
    let mut poses = Vec::new();
    let triple: Vec<usize> = match std::env::var("FRAMES") {
        Ok(f) => f.split(',').map(|x| x.parse().unwrap()).collect(),
        Err(_) => vec![start - step, start, start + step],
    };
    for k in triple {
        let r = &rows[k];
        let img = image::open(root.join("rgb").join(format!("{}.jpg", r[1])))
            .unwrap()
            .to_rgb8();
        let small = image::imageops::resize(
            &img,
            side,
            side * 3 / 4,
            image::imageops::FilterType::Triangle,
        );
        let mut f = disk
            .extract(&RgbF32::from_rgb8(&small), &DiskConfig::dpv_slam())
            .unwrap();
        let s = 640.0 / side as f32;
        for p in &mut f.keypoints {
            let (u, v) = loopd_geometry::Camera {
                distortion: dist.to_vec(),
                ..loopd_geometry::Camera::pinhole(fx, fy, cx, cy, 640, 480)
            }
            .undistort_pixel(
                ((p[0] + 0.5) * s - 0.5) as f64,
                ((p[1] + 0.5) * s - 0.5) as f64,
            );
            *p = [u as f32, v as f32];
        }
        f.image_width = 640;
        f.image_height = 480;
        let mut v: Vec<f64> = r[4..11].iter().map(|x| x.parse().unwrap()).collect();
        if let Ok(path) = std::env::var("POSES") {
            let t: f64 = r[1].parse().unwrap();
            let txt = std::fs::read_to_string(path).unwrap();
            let best = txt
                .lines()
                .filter(|l| !l.starts_with('#'))
                .map(|l| {
                    l.split_whitespace()
                        .map(|x| x.parse::<f64>().unwrap())
                        .collect::<Vec<f64>>()
                })
                .min_by(|a, b| (a[0] - t).abs().total_cmp(&(b[0] - t).abs()))
                .unwrap();
            v = best[1..8].to_vec();
        }
        poses.push(SE3::from_parts(
            UnitQuaternion::from_quaternion(Quaternion::new(v[6], v[3], v[4], v[5])),
            Vector3::new(v[0], v[1], v[2]),
        ));
        println!("frame {k}: {} keypoints", f.len());
        feats.push(f);
    }
    let host_from = |i: usize| poses[1].inverse().compose(&poses[i]);
    let m = G(&glue);
    let p = VerifyParams {
        max_reprojection_px: std::env::var("GATE")
            .map(|s| s.parse().unwrap())
            .unwrap_or(2.0),
        min_observations: std::env::var("MINOBS")
            .map(|s| s.parse().unwrap())
            .unwrap_or(2),
        ..VerifyParams::default()
    };
    let cam = Pinhole { fx, fy, cx, cy };
    let t = Triplet {
        host: &feats[1],
        world_from_host: SE3::identity(),
        neighbours: vec![(&feats[0], host_from(0)), (&feats[2], host_from(2))],
        depth: HostDepth::None,
        camera: cam,
    };
    let l = lift(&t, &m, &p).unwrap();
    println!("tried {} lifted {}", l.tried, l.points.len());
    println!(
        "baseline prev {:.4} m, next {:.4} m; rot prev {:.2} deg",
        host_from(0).translation.norm(),
        host_from(2).translation.norm(),
        host_from(0).rotation.angle().to_degrees()
    );
    // Reasons.
    let m01 = glue
        .match_features(
            (&feats[0]).into(),
            (&feats[1]).into(),
            &LightGlueConfig::default(),
        )
        .unwrap();
    println!("matches prev-host {}", m01.pairs.len());
    let tp = TriangulationParams {
        max_reprojection_px: std::env::var("GATE")
            .map(|s| s.parse().unwrap())
            .unwrap_or(2.0),
        min_depth: 1e-9,
        max_depth: f64::INFINITY,
        min_parallax_deg: 0.5,
        ..TriangulationParams::default()
    };
    let mut reasons = std::collections::BTreeMap::new();
    for [a, b] in &m01.pairs {
        let kp = feats[0].keypoints[*a as usize];
        let hk = feats[1].keypoints[*b as usize];
        let r = triangulate_hosted(
            &cam,
            &SE3::identity(),
            &Vector2::new(hk[0] as f64, hk[1] as f64),
            &[(host_from(0), Vector2::new(kp[0] as f64, kp[1] as f64))],
            None,
            &tp,
        );
        let key = match r {
            Ok(_) => "ok".to_string(),
            Err(e) => format!("{e:?}")
                .split('(')
                .next()
                .unwrap()
                .split(' ')
                .next()
                .unwrap()
                .to_string(),
        };
        *reasons.entry(key).or_insert(0) += 1;
    }
    println!("two-view reasons: {reasons:?}");
}
