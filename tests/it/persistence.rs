//! Keyframes streamed over gRPC are read back over HTTP and gRPC, and are identical after a restart.

use loopd_proto::v1 as pb;
use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event;
use tokio_stream::StreamExt;

use crate::common::*;

/// Streams `frames` on one StreamKeyframes call and returns the acknowledged ids in order.
pub async fn stream_all(
    client: &mut loopd_proto::v1::loop_closure_client::LoopClosureClient<tonic::transport::Channel>,
    session: &str,
    frames: &[Frame],
) -> Vec<u64> {
    let msgs: Vec<pb::StreamKeyframesRequest> = frames
        .iter()
        .map(|f| pb::StreamKeyframesRequest {
            item: Some(Item::Keyframe(keyframe(session, f))),
        })
        .collect();
    let mut responses = client
        .stream_keyframes(tokio_stream::iter(msgs))
        .await
        .expect("stream")
        .into_inner();
    let mut acked = Vec::new();
    while let Some(r) = responses.next().await {
        match r.expect("stream item").event {
            Some(Event::Ack(a)) => {
                acked.push(a.keyframe_id);
                if acked.len() == frames.len() {
                    break;
                }
            }
            other => panic!("unexpected event {other:?}"),
        }
    }
    acked
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streamed_keyframes_read_back_over_both_apis_and_survive_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let frames = tum_frames(60);
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let session = create_session(&mut client, "fr1_rpy").await;
    let acked = stream_all(&mut client, &session.id, &frames).await;
    assert_eq!(
        acked,
        frames.iter().map(|f| f.index).collect::<Vec<_>>(),
        "every keyframe acknowledged, in order"
    );

    // gRPC read-back: poses and image bytes exactly as sent.
    let before = snapshot(&mut client, &session.id).await;
    assert_eq!(before.keyframes.len(), frames.len());
    for ((k, img), f) in before.keyframes.iter().zip(&before.images).zip(&frames) {
        assert_eq!(k.0, f.index);
        assert_eq!(k.1, f.timestamp);
        assert_eq!(k.2, Some(f.pose));
        assert_eq!(img, &f.jpeg, "image bytes of keyframe {}", f.index);
    }
    assert_eq!(before.trajectory.revision, 0);

    // HTTP read-back.
    let http = crate::http_client::Client::new();
    let base = format!("http://{}", server.http_addr);
    let s: serde_json::Value = http
        .get_json(format!("{base}/v1/sessions/{}", session.id))
        .await;
    assert_eq!(s["keyframe_count"], 60);
    let list: serde_json::Value = http
        .get_json(format!("{base}/v1/sessions/{}/keyframes", session.id))
        .await;
    let kfs = list["keyframes"].as_array().unwrap();
    assert_eq!(kfs.len(), 60);
    for (k, f) in kfs.iter().zip(&frames) {
        let t = &k["world_from_camera"]["translation"];
        let q = &k["world_from_camera"]["rotation_xyzw"];
        assert_eq!(
            [t[0].as_f64(), t[1].as_f64(), t[2].as_f64()],
            [Some(f.pose.tx), Some(f.pose.ty), Some(f.pose.tz)]
        );
        assert_eq!(
            [q[0].as_f64(), q[1].as_f64(), q[2].as_f64(), q[3].as_f64()],
            [
                Some(f.pose.qx),
                Some(f.pose.qy),
                Some(f.pose.qz),
                Some(f.pose.qw)
            ]
        );
    }
    for f in frames.iter().step_by(7) {
        let r = http
            .get(format!(
                "{base}/v1/sessions/{}/keyframes/{}/image",
                session.id, f.index
            ))
            .send()
            .await
            .unwrap();
        assert_eq!(r.headers()["content-type"], "image/jpeg");
        assert_eq!(r.bytes().await.unwrap().as_ref(), f.jpeg.as_slice());
    }
    let tum = http
        .get_text(format!(
            "{base}/v1/sessions/{}/trajectory?format=tum",
            session.id
        ))
        .await;
    assert_eq!(tum.lines().filter(|l| !l.starts_with('#')).count(), 60);

    // Restart on the same directory: everything is back, identical.
    server.shutdown().await;
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let sessions = list_sessions(&mut client).await;
    assert_eq!(sessions.len(), 1);
    assert_eq!(sessions[0].id, session.id);
    assert_eq!(sessions[0].keyframe_count, 60);
    let after = snapshot(&mut client, &session.id).await;
    assert_eq!(after, before);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pose_updates_change_the_client_pose_and_persist() {
    let dir = tempfile::tempdir().unwrap();
    let frames = tum_frames(3);
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let session = create_session(&mut client, "updates").await;
    stream_all(&mut client, &session.id, &frames).await;
    let new_pose = pb::Pose {
        tx: 9.0,
        ty: 8.0,
        tz: 7.0,
        qx: 0.0,
        qy: 0.0,
        qz: 0.0,
        qw: 1.0,
    };
    let upd = pb::StreamKeyframesRequest {
        item: Some(Item::PoseUpdate(pb::PoseUpdate {
            session_id: session.id.clone(),
            keyframe_id: frames[1].index,
            world_from_camera: Some(new_pose),
            ..Default::default()
        })),
    };
    let mut r = client
        .stream_keyframes(tokio_stream::iter(vec![upd]))
        .await
        .unwrap()
        .into_inner();
    match r.next().await.unwrap().unwrap().event {
        Some(Event::Ack(a)) => assert!(a.pose_update && a.keyframe_id == frames[1].index),
        other => panic!("expected an ack, got {other:?}"),
    }
    // A batch is all or none: one unknown keyframe, or one named twice, and nothing of it is
    // stored; a valid one is acknowledged once, by its id.
    let moved = |tx: f64| pb::Pose { tx, ..new_pose };
    let update = |k: u64, tx: f64, scale: f64| pb::PoseUpdate {
        keyframe_id: k,
        world_from_camera: Some(moved(tx)),
        applied_revision: 0,
        scale,
        ..Default::default()
    };
    let batch = |batch_id: u64, poses: Vec<pb::PoseUpdate>| pb::StreamKeyframesRequest {
        item: Some(Item::PoseBatch(pb::PoseBatch {
            session_id: session.id.clone(),
            batch_id,
            poses,
        })),
    };
    let (k0, k2) = (frames[0].index, frames[2].index);
    let requests = vec![
        batch(1, vec![update(k0, 1.0, 1.0), update(k2 + 1000, 2.0, 1.0)]),
        batch(2, vec![update(k0, 1.0, 1.0), update(k0, 2.0, 1.0)]),
        batch(3, vec![update(k0, 1.0, f64::NAN)]),
        batch(4, vec![update(k0, 3.0, 0.5), update(k2, 4.0, 0.0)]),
    ];
    let mut r = client
        .stream_keyframes(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let mut answers = Vec::new();
    for _ in 0..4 {
        answers.push(r.next().await.unwrap().unwrap().event);
    }
    let rejected = |e: &Option<Event>| match e {
        Some(Event::Rejected(x)) => Some((x.pose_batch_id, x.code, x.message.clone())),
        _ => None,
    };
    let (id, code, message) = rejected(&answers[0]).expect("batch 1 refused");
    assert_eq!((id, code), (1, tonic::Code::NotFound as i32), "{message}");
    assert!(message.contains(&format!("{}", k2 + 1000)), "{message}");
    let (id, code, message) = rejected(&answers[1]).expect("batch 2 refused");
    assert_eq!(
        (id, code),
        (2, tonic::Code::InvalidArgument as i32),
        "{message}"
    );
    assert!(message.contains("twice"), "{message}");
    let (id, code, message) = rejected(&answers[2]).expect("batch 3 refused");
    assert_eq!(
        (id, code),
        (3, tonic::Code::InvalidArgument as i32),
        "{message}"
    );
    assert!(message.contains("scale"), "{message}");
    match &answers[3] {
        Some(Event::Ack(a)) => assert!(a.pose_update && a.pose_batch_id == 4 && a.keyframe_id == 0),
        other => panic!("expected batch 4's ack, got {other:?}"),
    }
    server.shutdown().await;
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let t = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session.id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(t.poses[1].world_from_camera, Some(new_pose));
    // Batch 4 only, with its client scales (0 reads as 1); the refused batches left no trace.
    assert_eq!(t.poses[0].world_from_camera, Some(moved(3.0)));
    assert_eq!(t.poses[2].world_from_camera, Some(moved(4.0)));
    assert_eq!(
        t.poses.iter().map(|p| p.scale).collect::<Vec<_>>(),
        vec![0.5, 1.0, 1.0]
    );
    // The original pose is kept for the resend check: an identical resend is still a duplicate.
    let ack = client
        .add_keyframe(keyframe(&session.id, &frames[1]))
        .await
        .unwrap()
        .into_inner();
    assert!(ack.duplicate);
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deleting_a_session_removes_it_and_only_it() {
    let dir = tempfile::tempdir().unwrap();
    let frames = tum_frames(4);
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let a = create_session(&mut client, "a").await;
    let b = create_session(&mut client, "b").await;
    stream_all(&mut client, &a.id, &frames).await;
    stream_all(&mut client, &b.id, &frames).await;
    let before_b = snapshot(&mut client, &b.id).await;
    let http = crate::http_client::Client::new();
    let r = http
        .delete(format!("http://{}/v1/sessions/{}", server.http_addr, a.id))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(v["deleted_keyframes"], 4);
    let err = client
        .get_session(pb::GetSessionRequest {
            session_id: a.id.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::NotFound);
    assert_eq!(snapshot(&mut client, &b.id).await, before_b);
    server.service.store().integrity_check().unwrap();
    server.shutdown().await;
}

/// The odometry noise a client declares reads back over gRPC and HTTP and survives a restart; a
/// session without one reads back without one; a NaN or non-positive σ is refused over both APIs
/// with the field's name, and nothing is stored for it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn declared_odometry_noise_reads_back_and_survives_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let noise = pb::OdometryNoise {
        translation: 1.3,
        rotation_rad: 0.025,
        log_scale: 0.01,
    };
    let declared = create_session_with_noise(&mut client, "monocular", Some(noise))
        .await
        .unwrap();
    assert_eq!(declared.odometry_noise, Some(noise));
    let plain = create_session(&mut client, "plain").await;
    assert_eq!(plain.odometry_noise, None);

    for bad in [
        pb::OdometryNoise {
            rotation_rad: f64::NAN,
            ..noise
        },
        pb::OdometryNoise {
            translation: 0.0,
            ..noise
        },
    ] {
        let e = create_session_with_noise(&mut client, "bad", Some(bad))
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("odometry_noise."), "{}", e.message());
    }
    let http = crate::http_client::Client::new();
    let base = format!("http://{}", server.http_addr);
    let r = http
        .post(format!("{base}/v1/sessions"))
        .json(&serde_json::json!({
            "name": "bad-http",
            "intrinsics": {"fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3,
                           "distortion": [], "width": 640, "height": 480},
            "odometry_noise": {"translation": 1.3, "rotation_rad": -1.0, "log_scale": 0.01}
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    let body = r.text().await.unwrap();
    assert!(body.contains("odometry_noise.rotation_rad"), "{body}");
    let s = get_json(&http, &format!("{base}/v1/sessions/{}", declared.id)).await;
    assert_eq!(s["odometry_noise"]["translation"], 1.3);
    assert_eq!(s["odometry_noise"]["rotation_rad"], 0.025);
    assert_eq!(s["odometry_noise"]["log_scale"], 0.01);
    assert_eq!(
        list_sessions(&mut client).await.len(),
        2,
        "nothing stored for the refusals"
    );

    server.shutdown().await;
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let sessions = list_sessions(&mut client).await;
    let by_id = |id: &str| sessions.iter().find(|s| s.id == id).unwrap().odometry_noise;
    assert_eq!(by_id(&declared.id), Some(noise));
    assert_eq!(by_id(&plain.id), None);
    server.shutdown().await;
}
