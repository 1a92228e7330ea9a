//! A server killed during an optimisation keeps its last committed revision.

use std::time::{Duration, Instant};

use loopd_proto::v1 as pb;

use super::support::*;
use crate::common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_killed_during_an_optimisation_keeps_its_last_committed_revision() {
    let dir = tempfile::tempdir().unwrap();
    let args = pipeline_args("0.0");
    let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    let fault = [("LOOPD_FAULT_OPTIMISE_DELAY_MS", "4000")];
    let mut server = spawn_server_with(dir.path(), 0, &args, &fault);
    let mut client = grpc(server.grpc).await;
    let session = create_session(&mut client, "kill-optimise").await.id;
    let (kfs, _) = aliased_keyframes(&session, 30, 14);
    let (first, second) = kfs.split_at(36);
    stream(&mut client, first.to_vec()).await;
    // The first optimisation commits (after the injected delay).
    wait_for(&mut client, &session, 1200, "a first revision", |s| {
        s.revision >= 1
    })
    .await;
    let seen: Vec<u64> = list_loops(&mut client, &session)
        .await
        .iter()
        .map(|l| l.id)
        .collect();
    // More aliased loops: verification accepts one, its optimisation starts and sleeps before
    // the commit (the loop's status stays "accepted" until the commit); kill the server then.
    stream(&mut client, second.to_vec()).await;
    let t = Instant::now();
    loop {
        let fresh = list_loops(&mut client, &session)
            .await
            .into_iter()
            .any(|l| !seen.contains(&l.id) && l.status == "accepted");
        if fresh {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(1200),
            "no new accepted loop"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // The last committed revision as the API serves it, right before the kill.
    let before = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let committed = before.revision;
    let _ = server.child.kill();
    let _ = server.child.wait();

    // After the restart: the committed revision is intact, the database is sound.
    let store = loopd::store::Store::open(dir.path()).expect("open store");
    store.integrity_check().expect("integrity");
    let latest = store.latest_revision(&session).unwrap();
    // Nothing half-written: the newest revision is the one served before the kill (or, if the
    // optimisation under way won the race and committed in the last instant, the next one).
    assert!(
        latest == committed || latest == committed + 1,
        "revision {latest} after the kill, {committed} served before"
    );
    let stored = store.revision_poses(&session, committed).unwrap();
    for p in &before.poses {
        if let Some(s) = stored.get(&p.keyframe_id) {
            let w = p.world_from_camera.unwrap();
            assert!(position_error(&w, &loopd::api::grpc::convert::pose_out(&s.pose)) < 1e-9);
            assert!((p.scale - s.scale).abs() < 1e-9);
        }
    }
    assert!(!stored.is_empty() && stored.len() <= before.poses.len());
    drop(store);
    // The restarted pipeline redoes the optimisation that was killed.
    let mut server = spawn_server_with(dir.path(), 0, &args, &[]);
    let mut client = grpc(server.grpc).await;
    wait_for(
        &mut client,
        &session,
        1200,
        "a revision after the restart",
        |s| s.revision > latest,
    )
    .await;
    let _ = server.child.kill();
    let _ = server.child.wait();
}
