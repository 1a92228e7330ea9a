//! Odometry tests against known answers: LK on real image patches with known subpixel shifts,
//! BA on a synthetic scene with known poses and depths, keyframe removal on synthetic motion.

use loopd_geometry::{Pinhole, SE3};
use nalgebra::{Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::ba::{self, BaEdge, BaOptions, BaPatch};
use super::config::VoConfig;
use super::image::{ImageF32, Pyramid};
use super::lk::Template;
use super::odometry::{Keyframe, Odometry, Patch};
use super::patches;
use super::projection::{project, ray, transform};

fn tum_frame(i: usize) -> ImageF32 {
    let ds = crate::dataset::open(
        &crate::dataset::tests::shared_data().join("tum_fr1_rpy"),
        None,
    )
    .unwrap();
    ImageF32::from_gray(&ds.load_gray(&ds.frames[i]).unwrap())
}

/// Separable Gaussian blur (σ = 1 px), so that resampling the real image is accurate.
fn blurred(img: &ImageF32) -> ImageF32 {
    let k: Vec<f32> = (-3..=3)
        .map(|i: i32| (-(i * i) as f32 / 2.0).exp())
        .collect();
    let norm: f32 = k.iter().sum();
    let pass = |src: &ImageF32, horizontal: bool| {
        let mut out = ImageF32::new(src.width, src.height);
        for y in 0..src.height {
            for x in 0..src.width {
                let mut acc = 0.0;
                for (t, w) in k.iter().enumerate() {
                    let o = t as isize - 3;
                    let (xx, yy) = if horizontal {
                        (x as isize + o, y as isize)
                    } else {
                        (x as isize, y as isize + o)
                    };
                    let xx = xx.clamp(0, src.width as isize - 1) as usize;
                    let yy = yy.clamp(0, src.height as isize - 1) as usize;
                    acc += w * src.get(xx, yy);
                }
                out.data[y * src.width + x] = acc / norm;
            }
        }
        out
    };
    pass(&pass(img, true), false)
}

/// Catmull–Rom bicubic resampling I'(x, y) = I(x − dx, y − dy): content moves by (+dx, +dy).
fn shifted(img: &ImageF32, dx: f32, dy: f32) -> ImageF32 {
    let cubic = |t: f32| -> [f32; 4] {
        let (t2, t3) = (t * t, t * t * t);
        [
            0.5 * (-t3 + 2.0 * t2 - t),
            0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
            0.5 * (-3.0 * t3 + 4.0 * t2 + t),
            0.5 * (t3 - t2),
        ]
    };
    let (fx, fy) = ((-dx).floor(), (-dy).floor());
    let (wx, wy) = (cubic(-dx - fx), cubic(-dy - fy));
    let mut out = ImageF32::new(img.width, img.height);
    for y in 0..img.height {
        for x in 0..img.width {
            let mut acc = 0.0;
            for (j, wyj) in wy.iter().enumerate() {
                let yy = (y as isize + fy as isize + j as isize - 1)
                    .clamp(0, img.height as isize - 1) as usize;
                for (i, wxi) in wx.iter().enumerate() {
                    let xx = (x as isize + fx as isize + i as isize - 1)
                        .clamp(0, img.width as isize - 1) as usize;
                    acc += wyj * wxi * img.get(xx, yy);
                }
            }
            out.data[y * img.width + x] = acc;
        }
    }
    out
}

#[test]
fn lk_recovers_known_subpixel_shifts_on_real_patches() {
    let img = blurred(&tum_frame(100));
    let src = Pyramid::build(img.clone(), 4);
    let valid = vec![true; img.width * img.height];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let centres = patches::select(&src.levels[1], &valid, img.width, 96, &mut rng);
    assert_eq!(centres.len(), 96);
    for (dx, dy) in [(0.37f32, -0.21f32), (2.63, 1.48), (-9.3, 6.7)] {
        let tgt = Pyramid::build(shifted(&img, dx, dy), 4);
        let mut errs: Vec<f32> = centres
            .iter()
            .filter_map(|c| {
                // Start at level 2 as the odometry does once initialised; a large motion starts
                // from a prediction 1.6 px off, as the motion model gives.
                let init = if dx.abs() > 5.0 {
                    [c[0] + dx + 1.3, c[1] + dy - 0.9]
                } else {
                    *c
                };
                let t = Template::new(&src, *c, 3).track(&tgt, init, [1.0, 0.0, 0.0, 1.0], 2)?;
                Some(((t.pos[0] - c[0] - dx).powi(2) + (t.pos[1] - c[1] - dy).powi(2)).sqrt())
            })
            .collect();
        assert!(
            errs.len() >= 68,
            "only {} of 96 patches tracked for shift ({dx}, {dy})",
            errs.len()
        );
        errs.sort_by(f32::total_cmp);
        let median = errs[errs.len() / 2];
        let p90 = errs[errs.len() * 9 / 10];
        // Edge-like (aperture-limited) patches make up the tail.
        assert!(
            median < 0.1 && p90 < 0.4,
            "shift ({dx}, {dy}): median {median} px, p90 {p90} px"
        );
        eprintln!(
            "LK shift ({dx}, {dy}): {} tracked, median error {median:.4} px, p90 {p90:.4} px",
            errs.len()
        );
    }
}

#[test]
fn lk_with_affine_prior_tracks_rotated_patches() {
    // Rotate the real image by 8° about a centre point; with the warp's affine as prior, LK finds
    // the rotated positions.
    let img = tum_frame(300);
    let (a, ca, sa) = (
        8f32.to_radians(),
        8f32.to_radians().cos(),
        8f32.to_radians().sin(),
    );
    let _ = a;
    let (ox, oy) = (320.0f32, 240.0f32);
    let mut rot = ImageF32::new(img.width, img.height);
    for y in 0..img.height {
        for x in 0..img.width {
            // Inverse map: source = R⁻¹ (p − o) + o.
            let (px, py) = (x as f32 - ox, y as f32 - oy);
            rot.data[y * img.width + x] =
                img.sample(ca * px + sa * py + ox, -sa * px + ca * py + oy);
        }
    }
    let src = Pyramid::build(img.clone(), 4);
    let tgt = Pyramid::build(rot, 4);
    let valid = vec![true; img.width * img.height];
    let centres = patches::select(
        &src.levels[1],
        &valid,
        img.width,
        96,
        &mut ChaCha8Rng::seed_from_u64(1),
    );
    let mut errs = Vec::new();
    for c in centres
        .iter()
        .filter(|c| ((c[0] - ox).powi(2) + (c[1] - oy).powi(2)).sqrt() < 200.0)
    {
        let (px, py) = (c[0] - ox, c[1] - oy);
        let truth = [ca * px - sa * py + ox, sa * px + ca * py + oy];
        let init = [truth[0] + 1.5, truth[1] - 1.0];
        if let Some(t) = Template::new(&src, *c, 3).track(&tgt, init, [ca, -sa, sa, ca], 1) {
            errs.push(((t.pos[0] - truth[0]).powi(2) + (t.pos[1] - truth[1]).powi(2)).sqrt());
        }
    }
    errs.sort_by(f32::total_cmp);
    assert!(errs.len() > 30);
    assert!(
        errs[errs.len() / 2] < 0.1,
        "median {}",
        errs[errs.len() / 2]
    );
}

const K: Pinhole = Pinhole {
    fx: 500.0,
    fy: 500.0,
    cx: 320.0,
    cy: 240.0,
};

/// A synthetic scene: `n` cameras on a smooth path, 40 patches per frame with known depths.
fn synthetic_scene(
    n: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<SE3>, Vec<BaPatch>, Vec<f64>, Vec<BaEdge>) {
    let poses: Vec<SE3> = (0..n)
        .map(|i| {
            let t = i as f64;
            SE3::exp(&Vector6::new(
                0.05 * t,
                -0.01 * t,
                0.02 * t,
                0.01 * t,
                0.02 * t,
                -0.005 * t,
            ))
        })
        .collect();
    let m = 40;
    let mut patches = Vec::new();
    let mut depths = Vec::new();
    for s in 0..n {
        for _ in 0..m {
            let (u, v) = (rng.random_range(40.0..600.0), rng.random_range(40.0..440.0));
            patches.push(BaPatch {
                source: s,
                ray: ray(&K, u, v),
            });
            depths.push(1.0 / rng.random_range(1.0..4.0));
        }
    }
    let edges = observe(&poses, &patches, &depths);
    (poses, patches, depths, edges)
}

/// Exact observations of every patch in every other frame (weight 1), ordered by patch.
fn observe(poses: &[SE3], patches: &[BaPatch], depths: &[f64]) -> Vec<BaEdge> {
    let mut edges = Vec::new();
    for (pi, p) in patches.iter().enumerate() {
        for t in 0..poses.len() {
            if t == p.source {
                continue;
            }
            let q = project(
                &K,
                &transform(&(poses[t] * poses[p.source].inverse()), &p.ray, depths[pi]),
            );
            edges.push(BaEdge {
                patch: pi,
                target: t,
                uv: [q.x, q.y],
                weight: 1.0,
            });
        }
    }
    edges
}

#[test]
fn ba_converges_from_a_perturbed_start() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (truth, patches, depths_true, edges) = synthetic_scene(6, &mut rng);
    // Fix poses 0 and 1 (t0 = 2) so the monocular scale is fixed and the truth is the optimum.
    let mut poses = truth.clone();
    for p in poses.iter_mut().skip(2) {
        let e = Vector6::from_fn(|_, _| rng.random_range(-0.02..0.02));
        *p = SE3::exp(&e) * *p;
    }
    let mut depths: Vec<f64> = depths_true
        .iter()
        .map(|d| d * rng.random_range(0.8..1.25))
        .collect();
    let opts = BaOptions {
        iterations: 10,
        huber_px: 1e9,
        width: 640.0,
        height: 480.0,
        depth_prior: 0.0,
    };
    let stats = ba::solve(&K, &opts, &mut poses, 2, &patches, &mut depths, &edges);
    assert!(
        stats.cost_before > 100.0,
        "perturbation too small: {}",
        stats.cost_before
    );
    assert!(stats.cost_after < 1e-6 * stats.cost_before, "{stats:?}");
    for (p, t) in poses.iter().zip(&truth) {
        let err = (*p * t.inverse()).log().norm();
        assert!(err < 1e-4, "pose error {err}");
    }
    for (d, t) in depths.iter().zip(&depths_true) {
        assert!((d / t - 1.0).abs() < 1e-3, "inverse depth {d} vs {t}");
    }
}

/// The inverse-depth prior: with parallax the data outweigh it (the truth stays the optimum to
/// within 1 %), and with a baseline of 1 mm and 0.5 px of pixel noise, where the reprojections
/// barely depend on depth, it keeps the depths near their median instead of letting the noise
/// scatter them towards the clamps.
#[test]
fn depth_prior_is_outweighed_by_parallax_and_holds_unobservable_depths() {
    let opts = |depth_prior| BaOptions {
        iterations: 10,
        huber_px: 1e9,
        width: 640.0,
        height: 480.0,
        depth_prior,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (truth, patches, depths_true, edges) = synthetic_scene(6, &mut rng);
    let mut poses = truth.clone();
    let mut depths: Vec<f64> = depths_true.iter().map(|d| d * 1.1).collect();
    ba::solve(
        &K,
        &opts(10.0),
        &mut poses,
        2,
        &patches,
        &mut depths,
        &edges,
    );
    let worst = depths
        .iter()
        .zip(&depths_true)
        .map(|(d, t)| (d / t - 1.0).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.01, "prior biased an observable depth by {worst}");

    // Rotation about the camera centre plus a 1 mm baseline: depth is nearly unobservable.
    let n = 6;
    let poses0: Vec<SE3> = (0..n)
        .map(|i| {
            let t = i as f64;
            SE3::exp(&Vector6::new(2e-4 * t, 0.0, 0.0, 0.01 * t, 0.02 * t, 0.0))
        })
        .collect();
    let mut noisy = observe(&poses0, &patches, &depths_true);
    for e in &mut noisy {
        e.uv[0] += rng.random_range(-0.5..0.5);
        e.uv[1] += rng.random_range(-0.5..0.5);
    }
    let spread = |prior: f64| {
        let mut poses = poses0.clone();
        let mut d = depths_true.clone();
        ba::solve(&K, &opts(prior), &mut poses, 2, &patches, &mut d, &noisy);
        let mut ratio: Vec<f64> = d.iter().zip(&depths_true).map(|(a, b)| a / b).collect();
        ratio.sort_by(f64::total_cmp);
        // Ratio of the 90th to the 10th percentile of estimated / true inverse depth.
        ratio[ratio.len() * 9 / 10] / ratio[ratio.len() / 10]
    };
    let (without, with) = (spread(0.0), spread(10.0));
    println!("inverse-depth spread p90/p10: without prior {without:.2}, with prior {with:.2}");
    assert!(with < 5.0, "prior did not hold the depths: spread {with}");
    assert!(without > 2.0 * with, "without {without}, with {with}");
}

#[test]
fn ba_two_iterations_reduce_the_cost_with_outliers_under_huber() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (truth, patches, depths_true, mut edges) = synthetic_scene(8, &mut rng);
    for e in edges.iter_mut().step_by(23) {
        e.uv[0] += 40.0; // gross outliers
    }
    let mut poses = truth.clone();
    for p in poses.iter_mut().skip(1) {
        *p = SE3::exp(&Vector6::from_fn(|_, _| rng.random_range(-0.01..0.01))) * *p;
    }
    let mut depths = depths_true.clone();
    let opts = BaOptions {
        iterations: 2,
        huber_px: 2.0,
        width: 640.0,
        height: 480.0,
        depth_prior: 0.0,
    };
    let mut last = f64::INFINITY;
    for _ in 0..5 {
        let s = ba::solve(&K, &opts, &mut poses, 1, &patches, &mut depths, &edges);
        assert!(s.cost_after <= s.cost_before + 1e-9);
        last = s.cost_after;
    }
    // Only the outliers remain: each costs about huber·(40 − huber/2).
    let n_out = edges.len().div_ceil(23) as f64;
    assert!(
        last < 1.1 * n_out * 2.0 * 39.0,
        "cost {last} for {n_out} outliers"
    );
    let err = (poses[7] * truth[7].inverse()).log().norm();
    let scale_free = err < 5e-3;
    assert!(scale_free, "last pose off by {err}");
}

/// An odometry whose keyframes are given directly (no images): patches spread over the image at
/// inverse depth 0.5.
fn synthetic_odometry(poses: &[SE3]) -> Odometry {
    let mut vo = Odometry::new(VoConfig::default(), K, 640, 480);
    vo.initialized = true;
    for (i, p) in poses.iter().enumerate() {
        let patches = (0..96)
            .map(|j| {
                let uv = [40.0 + (j % 12) as f32 * 50.0, 40.0 + (j / 12) as f32 * 50.0];
                Patch {
                    uv,
                    ray: ray(&K, uv[0] as f64, uv[1] as f64),
                    inv_depth: 0.5,
                    template: None,
                }
            })
            .collect();
        vo.kfs.push(Keyframe {
            frame_id: i,
            timestamp_s: i as f64 / 30.0,
            camera_from_world: *p,
            pyramid: None,
            archive: None,
            patches,
            exported: false,
        });
    }
    vo
}

#[test]
fn motion_magnitude_is_dpvos_half_full_half_translation_flow() {
    // Pure rotation about y by θ: the full flow of the centre patch is fx·tanθ, the translation-only
    // flow is zero; for a pure translation both flows equal the parallax.
    let theta: f64 = 0.05;
    let rot = SE3::exp(&Vector6::new(0.0, 0.0, 0.0, 0.0, theta, 0.0));
    let mut vo = synthetic_odometry(&[SE3::identity(), rot]);
    vo.kfs[0].patches.truncate(1);
    let c = [320.0f32, 240.0];
    vo.kfs[0].patches[0].uv = c;
    vo.kfs[0].patches[0].ray = ray(&K, 320.0, 240.0);
    let m = vo.motion_magnitude(0, 1);
    assert!((m - 0.5 * 500.0 * theta.tan()).abs() < 1e-9, "{m}");
    let tr = SE3::from_parts(
        nalgebra::UnitQuaternion::identity(),
        Vector3::new(0.1, 0.0, 0.0),
    );
    vo.kfs[1].camera_from_world = tr;
    // Inverse depth 0.5 → depth 2 m: parallax fx·0.1/2 = 25 px.
    assert!((vo.motion_magnitude(0, 1) - 25.0).abs() < 1e-9);
}

/// A removed keyframe follows both neighbours: when the bundle adjustment later moves the next
/// keyframe, the removed frame moves by its share of the time between them (here half), where
/// DPVO's one-sided chain would leave it behind and jump at the next keyframe.
#[test]
fn removed_keyframe_pose_blends_both_neighbours() {
    let at = |x: f64| {
        SE3::from_parts(
            nalgebra::UnitQuaternion::identity(),
            Vector3::new(-x, 0.0, 0.0),
        )
    };
    // camera_from_world of cameras at x = 0, 1, 2 (frames 0, 1, 2 at 30 Hz).
    let mut vo = synthetic_odometry(&[at(0.0), at(1.0), at(2.0)]);
    vo.remove_keyframe(1);
    assert_eq!(vo.kfs.len(), 2);
    // Frame 2 moves to x = 2.3 after the removal.
    vo.kfs[1].camera_from_world = at(2.3);
    let traj = vo.trajectory();
    let x1 = traj[&1].translation.x;
    assert!(
        (x1 - 1.15).abs() < 1e-9,
        "removed frame at x = {x1}, expected 1.15"
    );
    assert!((traj[&2].translation.x - 2.3).abs() < 1e-12);
    // A correction with scale 2 scales both stored relative motions.
    let n = vo.apply_corrections(&[
        super::KeyframeCorrection {
            frame_id: 0,
            world_from_camera: at(0.0).inverse(),
            scale: 2.0,
            reference: None,
        },
        super::KeyframeCorrection {
            frame_id: 2,
            world_from_camera: at(4.6).inverse(),
            scale: 2.0,
            reference: None,
        },
    ]);
    assert_eq!(n, 2);
    let x1 = vo.trajectory()[&1].translation.x;
    assert!(
        (x1 - 2.3).abs() < 1e-9,
        "after the correction x = {x1}, expected 2.3"
    );
}

#[test]
fn keyframe_removal_follows_dpvos_rule() {
    // Slow motion: 1 cm per frame at 2 m depth ≈ 2.5 px flow per frame ≪ 60 px → keyframe n−4
    // is removed and its pose is kept as a relative motion.
    let slow: Vec<SE3> = (0..10)
        .map(|i| {
            SE3::from_parts(
                nalgebra::UnitQuaternion::identity(),
                Vector3::new(-0.01 * i as f64, 0.0, 0.0),
            )
        })
        .collect();
    let mut vo = synthetic_odometry(&slow);
    vo.keyframe_removal();
    assert_eq!(vo.kfs.len(), 9);
    assert!(
        vo.kfs.iter().all(|k| k.frame_id != 6),
        "keyframe n−4 = 6 must be removed"
    );
    let traj = vo.trajectory();
    assert_eq!(traj.len(), 10);
    let err = (traj[&6] * slow[6]).log().norm(); // world_from_camera · camera_from_world = I
    assert!(err < 1e-12, "removed frame's pose off by {err}");
    // Stable keyframes: those below n − 10 (none of 9 here).
    assert!(vo.take_stable_keyframes().is_empty());

    // Fast motion: 20 cm per frame → flow 50 px per frame, 100 px over i→j ≥ 60 px → kept.
    let fast: Vec<SE3> = (0..10)
        .map(|i| {
            SE3::from_parts(
                nalgebra::UnitQuaternion::identity(),
                Vector3::new(-0.2 * i as f64, 0.0, 0.0),
            )
        })
        .collect();
    let mut vo = synthetic_odometry(&fast);
    vo.keyframe_removal();
    assert_eq!(vo.kfs.len(), 10);

    // Threshold in full-res px: flow i→j of just under / just over 60 px.
    for (step, removed) in [(0.1195, true), (0.1205, false)] {
        let poses: Vec<SE3> = (0..10)
            .map(|i| {
                SE3::from_parts(
                    nalgebra::UnitQuaternion::identity(),
                    Vector3::new(-step * i as f64, 0.0, 0.0),
                )
            })
            .collect();
        let mut vo = synthetic_odometry(&poses);
        vo.keyframe_removal();
        assert_eq!(vo.kfs.len() == 9, removed, "step {step}");
    }
}

#[test]
fn removal_window_drops_old_edges_and_publishes_stable_keyframes() {
    let poses: Vec<SE3> = (0..30)
        .map(|i| {
            SE3::from_parts(
                nalgebra::UnitQuaternion::identity(),
                Vector3::new(-0.3 * i as f64, 0.0, 0.0),
            )
        })
        .collect();
    let mut vo = synthetic_odometry(&poses);
    for s in 0..30 {
        vo.edges.push(super::odometry::Edge {
            source: s,
            patch: 0,
            target: (s + 1).min(29),
            uv: [0.0, 0.0],
            weight: 1.0,
        });
    }
    vo.keyframe_removal();
    assert!(vo.edges.iter().all(|e| e.source >= 30 - 22));
    let stable = vo.take_stable_keyframes();
    assert_eq!(
        stable.iter().map(|k| k.frame_id).collect::<Vec<_>>(),
        (0..20).collect::<Vec<_>>()
    );
    assert!((stable[3].world_from_camera.translation - Vector3::new(0.9, 0.0, 0.0)).norm() < 1e-12);
}

#[test]
fn correction_moves_the_window_with_its_newest_corrected_keyframe() {
    let poses: Vec<SE3> = (0..12)
        .map(|i| {
            SE3::exp(&Vector6::new(
                -0.1 * i as f64,
                0.0,
                0.02 * i as f64,
                0.0,
                0.01 * i as f64,
                0.0,
            ))
        })
        .collect();
    let mut vo = synthetic_odometry(&poses);
    let s = 2.0;
    let g = SE3::exp(&Vector6::new(0.5, -0.2, 0.1, 0.1, 0.2, -0.3));
    // Server's Sim(3) correction world' = g·(s·world) applied to keyframes 0..=5.
    let corr: Vec<_> = (0..=5)
        .map(|i| {
            let w = poses[i].inverse();
            super::KeyframeCorrection {
                frame_id: i,
                world_from_camera: g * SE3::from_parts(w.rotation, w.translation * s),
                scale: s,
                reference: None,
            }
        })
        .collect();
    assert_eq!(vo.apply_corrections(&corr), 12);
    for (i, kf) in vo.kfs.iter().enumerate() {
        let w = poses[i].inverse();
        let want = g * SE3::from_parts(w.rotation, w.translation * s);
        let err = (kf.camera_from_world.inverse() * want.inverse())
            .log()
            .norm();
        assert!(err < 1e-9, "keyframe {i}: {err}");
        assert!((kf.patches[0].inv_depth - 0.25).abs() < 1e-12);
    }
}

/// Rotation error of the odometry against TUM's ground truth on fr1_rpy's first 130 frames, where
/// the hand-held camera pans at up to 3.5° per frame and reverses three times: RMSE over the
/// frame pairs (i, i + 10) of ∠(R_gt,i⁻¹·R_gt,i+10, R_est,i⁻¹·R_est,i+10), in degrees.
fn fr1_rpy_rotation_rmse(cfg: VoConfig) -> f64 {
    use crate::dataset::read_tum_trajectory;
    use nalgebra::UnitQuaternion;
    let root = crate::dataset::tests::shared_data().join("tum_fr1_rpy");
    let mut ds = crate::dataset::open(&root, None).unwrap();
    ds.frames.truncate(130);
    let mut runner = super::VoRunner::new(ds, cfg).unwrap();
    while runner.step().unwrap().is_some() {}
    let est = runner.finish();
    let gt = read_tum_trajectory(&root.join("groundtruth.txt")).unwrap();
    let nearest = |t: f64| -> Option<UnitQuaternion<f64>> {
        let k = gt.partition_point(|(tg, _)| *tg < t);
        [k.saturating_sub(1), k.min(gt.len() - 1)]
            .into_iter()
            .map(|k| &gt[k])
            .filter(|(tg, _)| (tg - t).abs() < 0.02)
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
            .map(|(_, p)| p.rotation)
    };
    let mut sq = Vec::new();
    for w in est.windows(11) {
        let ((ta, a), (tb, b)) = (&w[0], &w[10]);
        let (Some(ga), Some(gb)) = (nearest(*ta), nearest(*tb)) else {
            continue;
        };
        let rel_gt = ga.inverse() * gb;
        let rel_est = a.rotation.inverse() * b.rotation;
        sq.push(rel_gt.angle_to(&rel_est).to_degrees().powi(2));
    }
    assert!(sq.len() > 100, "{} pairs", sq.len());
    (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
}

/// The rotation prior keeps the odometry's rotation through fast pans and their reversals: RMSE
/// over 10 frames below 3.5° (measured 2.93° at the default seed 0); without it the
/// constant-velocity prediction carries the camera past each reversal and the error is several
/// times larger (measured 17.2°), which shows the bound can fail.
#[test]
fn rotation_prior_keeps_the_rotation_through_pan_reversals() {
    let with = fr1_rpy_rotation_rmse(VoConfig::default());
    let without = fr1_rpy_rotation_rmse(VoConfig {
        rotation_prior: false,
        ..VoConfig::default()
    });
    eprintln!("rotation RMSE over 10 frames: {with:.2} deg with the prior, {without:.2} without");
    assert!(with < 3.5, "with the rotation prior: {with:.2} deg");
    assert!(
        without > 2.0 * with,
        "without: {without:.2} deg, with: {with:.2} deg"
    );
}

/// A correction with a reference pose is the world Sim(3) C = (s, R_c, t_c) that takes the
/// reference to the server's pose, applied to wherever the keyframe is now: target(P) = C·P
/// (rotation R_c·R_P, centre s·R_c·t_P + t_c), computed here from C directly.
#[test]
fn correction_with_a_reference_applies_the_servers_sim3_to_the_current_pose() {
    let rot = |x: f64, y: f64, z: f64| nalgebra::UnitQuaternion::from_euler_angles(x, y, z);
    let (s, rc, tc) = (1.7, rot(0.2, -0.4, 0.9), Vector3::new(0.3, -1.2, 2.0));
    let apply = |p: &SE3| SE3::from_parts(rc * p.rotation, rc * p.translation * s + tc);
    let reference = SE3::from_parts(rot(0.1, 0.5, -0.3), Vector3::new(1.0, 2.0, -0.5));
    let current = SE3::from_parts(rot(0.15, 0.45, -0.2), Vector3::new(1.1, 1.8, -0.4));
    let c = super::KeyframeCorrection {
        frame_id: 0,
        world_from_camera: apply(&reference),
        scale: s,
        reference: Some(reference),
    };
    let close = |a: &SE3, b: &SE3| (a.inverse() * *b).log().norm() < 1e-9;
    assert!(close(&c.target(&reference), &c.world_from_camera));
    assert!(close(&c.target(&current), &apply(&current)));
    // Without a reference the server's pose is set as it is.
    let absolute = super::KeyframeCorrection {
        reference: None,
        ..c
    };
    assert!(close(&absolute.target(&current), &c.world_from_camera));
}

/// Keyframes out along x and back (camera_from_world of a camera at x, looking along z): the
/// proximity pairs join each new keyframe to the old one at the same place (± 1, the NMS
/// neighbourhood), and only old keyframes out of the removal window are paired.
#[test]
fn proximity_pairs_join_a_return_to_the_old_keyframe_at_the_same_place() {
    let xs: Vec<f64> = (0..25)
        .map(|i| 0.1 * i as f64)
        .chain((0..25).map(|i| 0.1 * (24 - i) as f64 + 0.03))
        .collect();
    let poses: Vec<SE3> = xs
        .iter()
        .map(|&x| {
            SE3::from_parts(
                nalgebra::UnitQuaternion::identity(),
                Vector3::new(-x, 0.0, 0.0),
            )
        })
        .collect();
    let vo = synthetic_odometry(&poses);
    let mut vo = vo;
    for kf in &mut vo.kfs {
        kf.archive = Some(super::proximity::Archive::from_image(&ImageF32::new(8, 8)));
    }
    // The new frames need images to be measured in; the old ones an archive.
    let n = vo.kfs.len();
    for j in n - 15..n {
        vo.kfs[j].pyramid = Some(Pyramid::build(ImageF32::new(64, 48), 1));
    }
    let pairs = vo.proximity_pairs();
    assert!(!pairs.is_empty());
    let l = n - vo.cfg.removal_window;
    let (new_lo, new_hi) = (n - 15, n - vo.cfg.keyframe_index);
    for &(i, j) in &pairs {
        assert!(i < l && j >= new_lo && j < new_hi, "({i}, {j})");
        // The flow is DPVO's flow_mag: half the full flow, half the translation-only flow, which
        // are equal here (no rotation): fx·|Δx|·d for inverse depth d = 0.5.
        let f = vo.proximity_flow(i, j).unwrap();
        assert!((f - K.fx * (xs[i] - xs[j]).abs() * 0.5).abs() < 1e-9, "{f}");
        assert!(f < vo.cfg.proximity.max_flow_px);
    }
    // Lowest flow first with NMS: every new frame's nearest old keyframe (by position) is taken,
    // or a pair within (± 1, ± 1) of it, which suppressed it.
    for j in new_lo..new_hi {
        let nearest = (0..l)
            .min_by(|&a, &b| (xs[a] - xs[j]).abs().total_cmp(&(xs[b] - xs[j]).abs()))
            .unwrap();
        assert!(
            pairs
                .iter()
                .any(|&(pi, pj)| pi.abs_diff(nearest) <= 1 && pj.abs_diff(j) <= 1),
            "new {j}: nearest {nearest} not paired near {pairs:?}"
        );
    }
    // No pair is above the flow limit.
    vo.cfg.proximity.max_flow_px = 1e-6;
    assert!(vo.proximity_pairs().is_empty());
}

/// The global adjustment with the inactive edges and loop edges: a trajectory out and back whose
/// return drifted (a growing offset), with odometry edges measured along the drifted poses (a
/// drifting odometry's) and loop edges from the old keyframes' patches at their true pixels in
/// the returning frames. Without the loop edges the drifted trajectory is already optimal and
/// stays; with them the return is pulled back onto the old keyframes.
#[test]
fn global_adjustment_with_loop_edges_removes_the_drift_of_a_return() {
    let truth: Vec<SE3> = (0..40)
        .map(|i| {
            let x = if i < 20 {
                0.1 * i as f64
            } else {
                0.1 * (39 - i) as f64
            };
            SE3::from_parts(
                nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.01 * i as f64, 0.0),
                Vector3::new(-x, 0.02 * (i % 3) as f64, 0.0),
            )
        })
        .collect();
    // Drift on the way back: keyframe i moved by 0.01·(i − 19) m along x (camera_from_world).
    let drifted: Vec<SE3> = truth
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let d = 0.01 * i.saturating_sub(19) as f64;
            SE3::from_parts(
                nalgebra::UnitQuaternion::identity(),
                Vector3::new(d, 0.0, 0.0),
            ) * *p
        })
        .collect();
    let edges = |vo: &Odometry, poses: &[SE3], s: usize, t: usize| -> Vec<super::odometry::Edge> {
        (0..vo.cfg.patches_per_frame)
            .filter_map(|k| {
                let p = &vo.kfs[s].patches[k];
                let x = transform(&(poses[t] * poses[s].inverse()), &p.ray, p.inv_depth);
                (x.z > 0.2).then(|| {
                    let c = project(&K, &x);
                    super::odometry::Edge {
                        source: s,
                        patch: k,
                        target: t,
                        uv: [c.x, c.y],
                        weight: 1.0,
                    }
                })
            })
            .collect()
    };
    let error = |vo: &Odometry| {
        vo.kfs[30..]
            .iter()
            .zip(&truth[30..])
            .map(|(k, t)| {
                (k.camera_from_world.inverse().translation - t.inverse().translation).norm()
            })
            .fold(0.0, f64::max)
    };
    let run = |with_loops: bool| {
        let mut vo = synthetic_odometry(&drifted);
        for s in 0..40 {
            for t in s + 1..(s + 4).min(40) {
                let e = edges(&vo, &drifted, s, t);
                vo.inactive.extend(e);
            }
        }
        if with_loops {
            for t in 30..40 {
                let e = edges(&vo, &truth, 39 - t, t);
                vo.inactive.extend(e);
            }
        }
        let before = error(&vo);
        vo.cfg.proximity.iterations = 10;
        vo.global_adjustment();
        (before, error(&vo))
    };
    let (before, without) = run(false);
    assert!(before > 0.15, "{before}");
    assert!(
        (without - before).abs() < 0.05 * before,
        "{before} -> {without}"
    );
    let (_, with) = run(true);
    assert!(with < 0.5 * before, "{before} -> {with}");
}
