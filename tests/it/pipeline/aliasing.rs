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
    server.shutdown().await;
}
