//! Crash safety: a server killed with SIGKILL while a client streams loses nothing it acknowledged.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use loopd_proto::v1 as pb;
use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event;
use rand::{Rng, SeedableRng};
use tokio_stream::StreamExt;

use crate::common::*;

/// Streams frames until the server dies, recording each acknowledged id.
async fn stream_until_dead(
    addr: std::net::SocketAddr,
    session: String,
    frames: Arc<Vec<Frame>>,
    acked: Arc<Mutex<Vec<u64>>>,
) {
    let Ok(mut client) =
        loopd_proto::v1::loop_closure_client::LoopClosureClient::connect(format!("http://{addr}"))
            .await
    else {
        return;
    };
    let msgs: Vec<pb::StreamKeyframesRequest> = frames
        .iter()
        .map(|f| pb::StreamKeyframesRequest {
            item: Some(Item::Keyframe(keyframe(&session, f))),
        })
        .collect();
    let Ok(r) = client.stream_keyframes(tokio_stream::iter(msgs)).await else {
        return;
    };
    let mut responses = r.into_inner();
    while let Some(Ok(r)) = responses.next().await {
        if let Some(Event::Ack(a)) = r.event {
            acked.lock().unwrap().push(a.keyframe_id);
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_at_20_random_moments_loses_no_acknowledged_keyframe() {
    let dir = tempfile::tempdir().unwrap();
    let frames = Arc::new(tum_frames(150));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20261214);
    let mut total_acked = 0usize;
    let mut sessions: Vec<(String, usize)> = Vec::new();
    for round in 0..20 {
        let mut server = spawn_server(dir.path(), 0);
        let mut client = grpc(server.grpc).await;
        let session = create_session(&mut client, &format!("crash-{round}"))
            .await
            .id;
        let acked = Arc::new(Mutex::new(Vec::new()));
        let task = tokio::spawn(stream_until_dead(
            server.grpc,
            session.clone(),
            frames.clone(),
            acked.clone(),
        ));
        let delay = Duration::from_millis(rng.random_range(5..600));
        tokio::time::sleep(delay).await;
        server.child.kill().expect("SIGKILL");
        server.child.wait().unwrap();
        let _ = tokio::time::timeout(Duration::from_secs(10), task).await;
        let acked = acked.lock().unwrap().clone();
        total_acked += acked.len();

        // Restart on the same directory and check every acknowledged keyframe, byte for byte.
        let mut restarted = spawn_server(dir.path(), 0);
        let mut client = grpc(restarted.grpc).await;
        let snap = snapshot(&mut client, &session).await;
        let stored: Vec<u64> = snap.keyframes.iter().map(|k| k.0).collect();
        for id in &acked {
            assert!(
                stored.contains(id),
                "round {round} (kill after {delay:?}): acknowledged keyframe {id} lost"
            );
        }
        // Whatever is stored (acknowledged or committed just before the kill) is intact.
        for (k, img) in snap.keyframes.iter().zip(&snap.images) {
            let f = &frames[k.0 as usize];
            assert_eq!(k.2, Some(f.pose), "round {round}: pose of keyframe {}", k.0);
            assert_eq!(img, &f.jpeg, "round {round}: image of keyframe {}", k.0);
        }
        // Earlier rounds' sessions are untouched.
        let all = list_sessions(&mut client).await;
        for (s, n) in &sessions {
            let count = all.iter().find(|x| &x.id == s).map(|x| x.keyframe_count);
            assert_eq!(
                count,
                Some(*n as u64),
                "an earlier session changed after round {round}"
            );
        }
        sessions.push((session, stored.len()));
        restarted.child.kill().unwrap();
        restarted.child.wait().unwrap();
    }
    assert!(
        total_acked > 0,
        "the kills all came before any acknowledgement: the test checked nothing"
    );
    let store = loopd::store::Store::open(dir.path()).unwrap();
    store.integrity_check().unwrap();
    eprintln!("20 kills, {total_acked} acknowledged keyframes checked");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_client_link_reconnects_and_resends_after_a_crash() {
    use loopd_client::link::stream::{LinkConfig, LinkEvent, Outgoing, run};
    let dir = tempfile::tempdir().unwrap();
    let frames = tum_frames(120);
    let port = free_port();
    let mut server = spawn_server(dir.path(), port);
    let mut client = grpc(server.grpc).await;
    let session = create_session(&mut client, "reconnect").await.id;
    drop(client);

    let endpoint = loopd_client::link::Target::plain(&format!("http://127.0.0.1:{port}")).unwrap();
    let (kf_tx, kf_rx) = tokio::sync::mpsc::channel(8);
    let (ev_tx, mut ev_rx) = tokio::sync::mpsc::channel(1024);
    let config = LinkConfig {
        session_id: session.clone(),
        max_in_flight: 8,
        reconnect_deadline: Duration::from_secs(30),
    };
    let link = tokio::spawn(run(endpoint, config, kf_rx, ev_tx));
    let sid = session.clone();
    let to_send = frames.clone();
    // After every 10th keyframe, a pose batch moves the last 10 by +1 m in x: sent before they
    // are acknowledged, so the link holds it until they are, and resends it after the crash.
    let producer = tokio::spawn(async move {
        for (i, f) in to_send.iter().enumerate() {
            kf_tx
                .send(Outgoing::Keyframe(keyframe(&sid, f)))
                .await
                .unwrap();
            if (i + 1) % 10 == 0 {
                let poses = to_send[i + 1 - 10..=i]
                    .iter()
                    .map(|g| pb::PoseUpdate {
                        keyframe_id: g.index,
                        world_from_camera: Some(moved(&g.pose)),
                        ..Default::default()
                    })
                    .collect();
                let batch = pb::PoseBatch {
                    session_id: sid.clone(),
                    batch_id: (i as u64 + 1) / 10,
                    poses,
                };
                kf_tx.send(Outgoing::Poses(batch)).await.unwrap();
            }
        }
    });
    // Kill once some keyframes are acknowledged, then restart on the same port.
    let mut acked = 0;
    while acked < 30 {
        if let Some(LinkEvent::Acked { .. }) = ev_rx.recv().await {
            acked += 1;
        }
    }
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut server = spawn_server(dir.path(), port);
    producer.await.unwrap();
    let stats = tokio::time::timeout(Duration::from_secs(60), link)
        .await
        .expect("link finishes")
        .unwrap()
        .unwrap();
    assert!(stats.reconnects >= 1, "{stats:?}");
    assert_eq!(stats.acknowledged, frames.len() as u64, "{stats:?}");
    assert_eq!(stats.rejected, 0);
    assert_eq!(stats.pose_batches, frames.len() as u64 / 10, "{stats:?}");
    assert_eq!(stats.pose_batches_rejected, 0, "{stats:?}");
    let mut client = grpc(server.grpc).await;
    let snap = snapshot(&mut client, &session).await;
    for (k, f) in snap.keyframes.iter().zip(&frames) {
        assert_eq!(
            k.2,
            Some(moved(&f.pose)),
            "keyframe {}'s pose update",
            f.index
        );
    }
    let ids: Vec<u64> = snap.keyframes.iter().map(|k| k.0).collect();
    assert_eq!(
        ids,
        frames.iter().map(|f| f.index).collect::<Vec<_>>(),
        "each keyframe stored exactly once"
    );
    for (img, f) in snap.images.iter().zip(&frames) {
        assert_eq!(img, &f.jpeg);
    }
    server.child.kill().unwrap();
    server.child.wait().unwrap();
}

/// `pose` moved by +1 m in x.
fn moved(pose: &pb::Pose) -> pb::Pose {
    pb::Pose {
        tx: pose.tx + 1.0,
        ..*pose
    }
}
