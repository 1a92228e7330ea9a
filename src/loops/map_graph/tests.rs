//! The pose graph of a map on synthetic trajectories: how loop and odometry σ balance.

use super::*;
use loopd_geometry::pose_graph;
use nalgebra::{UnitQuaternion, Vector3};

/// World-from-camera poses of a camera that pans out (1° and 1 cm per keyframe) and back,
/// ending 3 cm beside where it started, and odometry that drifts 0.4° in roll per edge.
fn there_and_back() -> (Vec<Sim3>, Vec<Sim3>) {
    let n = 41;
    let truth: Vec<Sim3> = (0..n)
        .map(|k| {
            let out = k.min(n - 1 - k) as f64;
            let yaw = out.to_radians();
            let side = 0.03 * k as f64 / (n - 1) as f64;
            Sim3::from_parts(
                UnitQuaternion::from_euler_angles(0.0, yaw, 0.0),
                Vector3::new(0.01 * out, 0.0, side),
                1.0,
            )
        })
        .collect();
    let drift = Sim3::from_parts(
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4f64.to_radians()),
        Vector3::zeros(),
        1.0,
    );
    let mut odo = vec![truth[0]];
    for k in 1..n {
        let rel = truth[k - 1].inverse().compose(&truth[k]);
        odo.push(odo[k - 1].compose(&rel).compose(&drift));
    }
    (truth, odo)
}

/// Odometry edges `k ← k+1` measured from consecutive `poses`, all with `information`.
fn chain_edges(poses: &[Sim3], information: Matrix7) -> Vec<Edge> {
    poses
        .windows(2)
        .enumerate()
        .map(|(k, w)| Edge {
            i: k,
            j: k + 1,
            i_from_j: w[0].inverse().compose(&w[1]),
            information,
            kind: EdgeKind::Odometry,
        })
        .collect()
}

fn errors(poses: &[Sim3], truth: &[Sim3]) -> (f64, f64) {
    let last = poses.len() - 1;
    let rot = poses[last]
        .rotation
        .angle_to(&truth[last].rotation)
        .to_degrees();
    let pos = poses
        .iter()
        .zip(truth)
        .map(|(p, t)| (p.translation - t.translation).norm())
        .sum::<f64>()
        / poses.len() as f64;
    (rot, pos)
}

/// A loop measured the way triangulation from a small baseline measures it (rotation right,
/// translation 0 where the truth is 3 cm, scale 0.6): with the default
/// `loop_sigma_triangulated` the pose graph follows its rotation, which removes most of the
/// drift at the loop, and weighs its translation and scale so little that the positions end
/// up better than the odometry's; the same loop with `loop_sigma` (for depth-lifted loops)
/// pulls the positions towards its wrong translation. (That a triangulated loop between
/// places metres apart still fails the χ² gate is
/// `tests/it/pipeline.rs::perceptual_aliasing_does_not_corrupt_the_trajectory`.)
#[test]
fn a_triangulated_loop_corrects_rotation_without_pulling_positions() {
    let cfg = crate::config::Config::defaults()
        .unwrap()
        .pipeline
        .optimisation;
    let (truth, odo) = there_and_back();
    let last = odo.len() - 1;
    let step = 0.01;
    let mut edges = chain_edges(&odo, information(cfg.odometry_sigma, step));
    let true_rel = truth[0].inverse().compose(&truth[last]);
    let measured = Sim3::from_parts(true_rel.rotation, Vector3::zeros(), 0.6);
    let params = PoseGraphParams {
        kernel: None,
        rejection_chi2: None,
        ..PoseGraphParams::default()
    };
    let solve = |sigma: [f64; 3], edges: &mut Vec<Edge>| {
        edges.truncate(last);
        edges.push(Edge {
            i: 0,
            j: last,
            i_from_j: measured,
            information: information(sigma, step),
            kind: EdgeKind::Loop,
        });
        errors(
            &pose_graph::optimize(&odo, edges, &params).unwrap().poses,
            &truth,
        )
    };
    let (rot0, pos0) = errors(&odo, &truth);
    let (rot_t, pos_t) = solve(cfg.loop_sigma_triangulated, &mut edges);
    let (rot_d, pos_d) = solve(cfg.loop_sigma, &mut edges);
    eprintln!(
        "odometry {rot0:.2} deg / {pos0:.4} m; triangulated σ {rot_t:.2} / {pos_t:.4}; \
         depth σ {rot_d:.2} / {pos_d:.4}"
    );
    assert!(
        rot_t < 0.25 * rot0,
        "rotation at the loop: {rot_t:.2} of {rot0:.2} deg"
    );
    assert!(
        pos_t < 1.05 * pos0,
        "positions: {pos_t:.4} m, odometry {pos0:.4} m"
    );
    assert!(
        pos_d > 1.5 * pos_t,
        "depth σ {pos_d:.4} m, triangulated σ {pos_t:.4} m"
    );
}

/// A session's declared odometry noise replaces the server's σ for its edges. Odometry that
/// drifts 3 mm sideways per 1 cm step, declared as the noisy front end it is, lets a loop
/// with the right translation (weighted as a triangulated loop) pull the positions back;
/// under the server's tight default the same loop barely moves them.
#[test]
fn declared_odometry_noise_weights_the_sessions_edges() {
    let cfg = crate::config::Config::defaults()
        .unwrap()
        .pipeline
        .optimisation;
    let (truth, _) = there_and_back();
    let last = truth.len() - 1;
    let drift = Sim3::from_parts(
        UnitQuaternion::identity(),
        Vector3::new(0.003, 0.0, 0.0),
        1.0,
    );
    let mut odo = vec![truth[0]];
    for k in 1..=last {
        let rel = truth[k - 1].inverse().compose(&truth[k]);
        odo.push(odo[k - 1].compose(&rel).compose(&drift));
    }
    let mut session = Session {
        id: "s".into(),
        name: "s".into(),
        map: "m".into(),
        intrinsics: crate::domain::Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            distortion: Vec::new(),
            width: 640,
            height: 480,
        },
        created_at: 0.0,
        keyframe_count: truth.len() as u64,
        trajectory_revision: 0,
        odometry_noise: None,
    };
    let params = PoseGraphParams {
        kernel: None,
        rejection_chi2: None,
        ..PoseGraphParams::default()
    };
    let step = 0.01;
    let solve = |s: &Session| {
        let mut edges = chain_edges(&odo, information(odometry_sigma(s, &cfg), step));
        edges.push(Edge {
            i: 0,
            j: last,
            i_from_j: truth[0].inverse().compose(&truth[last]),
            information: information(cfg.loop_sigma_triangulated, step),
            kind: EdgeKind::Loop,
        });
        errors(
            &pose_graph::optimize(&odo, &edges, &params).unwrap().poses,
            &truth,
        )
        .1
    };
    let pos0 = errors(&odo, &truth).1;
    let pos_default = solve(&session);
    session.odometry_noise = Some(crate::domain::OdometryNoise {
        translation: 1.3,
        rotation_rad: 0.025,
        log_scale: 0.01,
    });
    let pos_declared = solve(&session);
    eprintln!("odometry {pos0:.4} m; server σ {pos_default:.4} m; declared σ {pos_declared:.4} m");
    assert!(pos_default > 0.8 * pos0, "{pos_default:.4} of {pos0:.4} m");
    assert!(
        pos_declared < 0.5 * pos0,
        "{pos_declared:.4} of {pos0:.4} m"
    );
}
