//! The CPU-host configuration end to end: XFeat + LighterGlue for description, retrieval
//! (xfeat-vlad) and verification, on real TUM fr1_rpy keyframes with ground-truth poses.

use std::collections::HashMap;

use super::support::*;
use crate::common::*;

/// Loops close with `backend = "xfeat-vlad"` (features follow the backend), every accepted loop's
/// Sim(3) is within 0.10 m and 5° of the ground-truth relative pose, and the stored descriptors
/// name XFeat's model. The server that ran every stage then serves the Grafana dashboard's check
/// ([`crate::deploy`]), and a restart of its up-to-date map adds no revision.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn xfeat_vlad_closes_true_loops_on_fr1_rpy() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = in_process_config(dir.path(), "0.0");
    cfg.pipeline.backend = loopd::config::Backend::XfeatVlad;
    cfg.pipeline.vocabulary = test_xfeat_vocabulary().display().to_string();
    let server = loopd::server::start(&cfg).await.expect("start");
    let mut client = grpc(server.grpc_addr).await;
    let session = create_session(&mut client, "xfeat").await.id;
    // Frames 0..472 every 8: fr1_rpy returns to its start views several times (revisit_pairs.txt
    // lists e.g. 136 <-> 352).
    let frames = tum_frames_every(8, 60);
    let gt: HashMap<u64, nalgebra::Isometry3<f64>> =
        frames.iter().map(|f| (f.index, iso(&f.pose))).collect();
    stream(
        &mut client,
        frames.iter().map(|f| keyframe(&session, f)).collect(),
    )
    .await;
    let st = wait_for(&mut client, &session, 600, "the pipeline to finish", |s| {
        s.idle && s.queried + 1 >= s.keyframes
    })
    .await;
    assert_eq!(st.backend, "xfeat-vlad");
    assert_eq!(st.described, 60);
    assert!(
        st.descriptor_model.starts_with("xfeat-vlad:xfeat@"),
        "{}",
        st.descriptor_model
    );
    let loops = list_loops(&mut client, &session).await;
    let accepted: Vec<_> = loops
        .iter()
        .filter(|l| l.status == "accepted" || l.status == "downweighted")
        .collect();
    eprintln!(
        "{} loops tried, {} accepted ({} verifications)",
        loops.len(),
        accepted.len(),
        st.verifications
    );
    assert!(!accepted.is_empty(), "no loop closed: {loops:?}");
    for l in &accepted {
        let m = l.match_from_query.as_ref().expect("a loop's Sim(3)");
        let got = iso(m.pose.as_ref().unwrap());
        let want = gt[&l.match_keyframe_id].inverse() * gt[&l.query_keyframe_id];
        let (dt, dr) = iso_error(&got, &want);
        eprintln!(
            "loop {} -> {}: {} inliers, {dt:.4} m, {dr:.2} deg, scale {:.4}",
            l.query_keyframe_id, l.match_keyframe_id, l.inliers, m.scale
        );
        assert!(
            dt < 0.10 && dr < 5.0,
            "loop {} -> {} is {dt:.3} m / {dr:.2} deg from the ground truth",
            l.query_keyframe_id,
            l.match_keyframe_id
        );
    }
    // The server has now run every pipeline stage: check the Grafana dashboard against its
    // /metrics here rather than run the pipeline again for it.
    crate::deploy::check_dashboard_against(server.http_addr, &mut client).await;

    // A restart of an up-to-date map resumes nothing: no new revision, the same trajectory.
    let before = status(&mut client, &session).await;
    assert!(before.revision > 0, "{before:?}");
    let poses = trajectory_of(&mut client, &session).await;
    server.shutdown().await;
    let server = loopd::server::start(&cfg).await.expect("restart");
    let mut client = grpc(server.grpc_addr).await;
    tokio::time::sleep(std::time::Duration::from_secs(2)).await;
    let after = wait_for(&mut client, &session, 60, "the restarted pipeline", |s| {
        s.idle
    })
    .await;
    assert_eq!(
        after.revision, before.revision,
        "a restart re-optimised an up-to-date map"
    );
    assert_eq!(trajectory_of(&mut client, &session).await, poses);

    // Pose updates re-optimise the map: a batch that restates every keyframe's pose as sent
    // (revision 0, scale 1) gives a new revision (the restart check follows it) whose poses are
    // those of the last, since the graph is the same.
    let batch = loopd_proto::v1::PoseBatch {
        session_id: session.clone(),
        batch_id: 1,
        poses: frames
            .iter()
            .map(|f| loopd_proto::v1::PoseUpdate {
                keyframe_id: f.index,
                world_from_camera: Some(f.pose),
                ..Default::default()
            })
            .collect(),
    };
    let mut r = client
        .stream_keyframes(tokio_stream::iter(vec![
            loopd_proto::v1::StreamKeyframesRequest {
                item: Some(loopd_proto::v1::stream_keyframes_request::Item::PoseBatch(
                    batch,
                )),
            },
        ]))
        .await
        .expect("stream")
        .into_inner();
    loop {
        use loopd_proto::v1::stream_keyframes_response::Event;
        match futures::StreamExt::next(&mut r).await {
            Some(Ok(m)) => match m.event {
                Some(Event::Ack(a)) if a.pose_batch_id == 1 => break,
                Some(Event::Rejected(x)) => panic!("the pose batch was refused: {x:?}"),
                _ => {}
            },
            other => panic!("the stream ended before the batch's ack: {other:?}"),
        }
    }
    let updated = wait_for(&mut client, &session, 120, "the re-optimisation", |s| {
        s.idle && s.revision > before.revision
    })
    .await;
    assert_eq!(updated.revision, before.revision + 1);
    let again = trajectory_of(&mut client, &session).await;
    assert_eq!(again.poses.len(), poses.poses.len());
    for (a, b) in again.poses.iter().zip(&poses.poses) {
        let (pa, pb) = (
            iso(a.world_from_camera.as_ref().unwrap()),
            iso(b.world_from_camera.as_ref().unwrap()),
        );
        let (dt, dr) = iso_error(&pa, &pb);
        assert!(
            dt < 1e-4 && dr < 1e-3 && (a.scale - b.scale).abs() < 1e-4,
            "keyframe {} moved by {dt} m, {dr} deg, scale {} -> {} with unchanged odometry",
            a.keyframe_id,
            b.scale,
            a.scale
        );
    }
    server.shutdown().await;
    // Those updates are older than the revision: a restart optimises nothing.
    let server = loopd::server::start(&cfg).await.expect("second restart");
    let mut client = grpc(server.grpc_addr).await;
    tokio::time::sleep(std::time::Duration::from_secs(2)).await;
    let last = wait_for(&mut client, &session, 60, "the restarted pipeline", |s| {
        s.idle
    })
    .await;
    assert_eq!(
        last.revision, updated.revision,
        "a restart redid an optimisation"
    );
    server.shutdown().await;
}

async fn trajectory_of(
    client: &mut loopd_proto::v1::loop_closure_client::LoopClosureClient<tonic::transport::Channel>,
    session: &str,
) -> loopd_proto::v1::Trajectory {
    client
        .get_trajectory(loopd_proto::v1::GetTrajectoryRequest {
            session_id: session.into(),
        })
        .await
        .expect("trajectory")
        .into_inner()
}
