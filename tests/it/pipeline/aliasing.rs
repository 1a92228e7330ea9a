//! Perceptual aliasing must not corrupt the trajectory.

use loopd_proto::v1 as pb;

use super::support::*;
use crate::common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn perceptual_aliasing_does_not_corrupt_the_trajectory() {
    aliasing_case(None).await;
}

/// The same with the session declaring `loopd-client run`'s loose odometry noise: odometry that
/// may bend by a step per keyframe must still not bend 3 m to an aliased loop.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn perceptual_aliasing_does_not_corrupt_a_loosely_weighted_trajectory() {
    let noise = loopd_client::commands::parse_odometry_noise(
        loopd_client::commands::run::DEFAULT_ODOMETRY_NOISE,
    )
    .unwrap()
    .0;
    assert!(noise.is_some());
    aliasing_case(noise).await;
}

async fn aliasing_case(odometry_noise: Option<pb::OdometryNoise>) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = in_process_config(dir.path(), "0.0");
    let server = loopd::server::start(&cfg).await.expect("start");
    let mut client = grpc(server.grpc_addr).await;
    let session = create_session_with_noise(&mut client, "aliasing", odometry_noise)
        .await
        .unwrap()
        .id;
    let (kfs, sent) = aliased_keyframes(&session, 30, 14);
    let n = kfs.len() as u64;
    stream(&mut client, kfs).await;
    wait_for(&mut client, &session, 1200, "the pipeline to finish", |s| {
        s.idle && s.queried + 1 >= n
    })
    .await;
    let loops = client
        .list_loops(pb::ListLoopsRequest {
            session_id: session.clone(),
        })
        .await
        .unwrap()
        .into_inner()
        .loops;
    let aliased: Vec<&pb::Loop> = loops
        .iter()
        .filter(|l| l.query_keyframe_id >= 100_000 && l.match_keyframe_id < 100_000)
        .collect();
    // Identical images pass verification: the false loops reach the pose graph...
    let in_graph =
        |l: &pb::Loop| ["accepted", "outlier", "downweighted"].contains(&l.status.as_str());
    assert!(
        aliased.iter().any(|l| in_graph(l)),
        "no aliased loop reached the pose graph, the test tests nothing: {loops:#?}"
    );
    // ...which must refuse them (a `place`, from the two-view check, never enters it).
    for l in &aliased {
        assert!(
            ["rejected", "outlier", "downweighted", "place"].contains(&l.status.as_str()),
            "aliased loop kept as accepted: {l:?}"
        );
    }
    let t = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(t.revision >= 1, "no optimisation ran");
    let worst = t
        .poses
        .iter()
        .zip(&sent)
        .map(|(p, s)| position_error(p.world_from_camera.as_ref().unwrap(), s))
        .fold(0.0, f64::max);
    assert!(
        worst < 0.05,
        "the trajectory moved {worst:.3} m from the (consistent) client poses"
    );
    if odometry_noise.is_none() {
        let in_graph = loops.iter().filter(|l| in_graph(l)).count();
        exported_graph_matches_the_store(dir.path(), &session, n as usize, in_graph);
    }
    server.shutdown().await;
}

/// `loopd graph export` writes the session's graph as the optimiser assembles it — a node per
/// keyframe, an odometry edge per step, a loop edge per loop in the graph — and `loopd graph
/// optimize` reads it back and lowers its error.
fn exported_graph_matches_the_store(
    data_dir: &std::path::Path,
    session: &str,
    keyframes: usize,
    loops: usize,
) {
    use loopd_geometry::EdgeKind;
    use loopd_geometry::g2o::{self, G2oGraph};
    let out = data_dir.join("exported.g2o");
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_loopd"))
            .args(args)
            .output()
            .expect("run loopd");
        assert!(
            o.status.success(),
            "loopd {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout).unwrap()
    };
    let dir = data_dir.to_str().unwrap();
    run(&[
        "graph",
        "export",
        "--data-dir",
        dir,
        "--session",
        session,
        "--out",
        out.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&out).unwrap();
    let G2oGraph::Sim3(g) = g2o::parse(&text).expect("parse the export") else {
        panic!("a Sim(3) graph");
    };
    assert_eq!(g.poses.len(), keyframes);
    let count = |k: EdgeKind| g.edges.iter().filter(|e| e.kind == k).count();
    assert_eq!(count(EdgeKind::Odometry), keyframes - 1);
    assert_eq!(count(EdgeKind::Loop), loops);
    assert!(text.contains(&format!("# node 0 session {session} keyframe ")));
    let solved = data_dir.join("solved.g2o");
    let json = run(&[
        "graph",
        "optimize",
        out.to_str().unwrap(),
        "--robust",
        "cauchy",
        "--json",
        "--out",
        solved.to_str().unwrap(),
    ]);
    let summary: serde_json::Value = serde_json::from_str(json.trim()).expect("one JSON line");
    assert_eq!(summary["nodes"], keyframes);
    assert_eq!(summary["loops"], loops);
    assert!(summary["final_error"].as_f64().unwrap() <= summary["initial_error"].as_f64().unwrap());
    let G2oGraph::Sim3(back) = g2o::parse(&std::fs::read_to_string(&solved).unwrap()).unwrap()
    else {
        panic!("a Sim(3) graph");
    };
    assert_eq!(
        (back.poses.len(), back.edges.len()),
        (g.poses.len(), g.edges.len())
    );
}
