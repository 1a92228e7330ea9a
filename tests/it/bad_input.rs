//! One test per malformed input: each checks the error code, that the message names the problem,
//! and that the stored data is unchanged.

use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event;
use tokio_stream::StreamExt;
use tonic::Code;
use tonic::transport::Channel;

use crate::common::*;

struct Fixture {
    server: loopd::server::RunningServer,
    client: LoopClosureClient<Channel>,
    session: String,
    frames: Vec<Frame>,
    before: Snapshot,
    next_good_id: u64,
    _dir: tempfile::TempDir,
}

/// Streams `keyframes` in one `StreamKeyframes` call; returns the response stream.
async fn open_stream(
    client: &mut LoopClosureClient<Channel>,
    keyframes: Vec<pb::Keyframe>,
) -> tonic::Streaming<pb::StreamKeyframesResponse> {
    let msgs: Vec<pb::StreamKeyframesRequest> = keyframes
        .into_iter()
        .map(|kf| pb::StreamKeyframesRequest {
            item: Some(Item::Keyframe(kf)),
        })
        .collect();
    client
        .stream_keyframes(tokio_stream::iter(msgs))
        .await
        .unwrap()
        .into_inner()
}

/// A server with one session holding three valid keyframes.
async fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let session = create_session(&mut client, "bad-input").await.id;
    let frames = tum_frames(4);
    for f in &frames[..3] {
        client.add_keyframe(keyframe(&session, f)).await.unwrap();
    }
    let before = snapshot(&mut client, &session).await;
    Fixture {
        server,
        client,
        session,
        frames,
        before,
        next_good_id: 1000,
        _dir: dir,
    }
}

impl Fixture {
    /// Sends `kf` by the unary call and checks the refusal; then checks nothing changed.
    async fn refused(&mut self, kf: pb::Keyframe, code: Code, needles: &[&str]) {
        let err = self
            .client
            .add_keyframe(kf.clone())
            .await
            .expect_err("must be refused");
        assert_eq!(err.code(), code, "{}", err.message());
        for n in needles {
            assert!(
                err.message().contains(n),
                "message {:?} should name {n:?}",
                err.message()
            );
        }
        // The stream refuses it the same way and stays open for the next keyframe.
        let mut good = keyframe(&self.session, &self.frames[3]);
        good.keyframe_id = self.next_good_id;
        self.next_good_id += 1;
        let mut r = open_stream(&mut self.client, vec![kf, good]).await;
        match r.next().await.unwrap().unwrap().event {
            Some(Event::Rejected(rej)) => {
                assert_eq!(rej.code, code as i32);
                for n in needles {
                    assert!(
                        rej.message.contains(n),
                        "stream message {:?} should name {n:?}",
                        rej.message
                    );
                }
            }
            other => panic!("expected Rejected, got {other:?}"),
        }
        match r.next().await.unwrap().unwrap().event {
            Some(Event::Ack(a)) => assert_eq!(a.keyframe_id, self.next_good_id - 1),
            other => panic!("expected the good keyframe's Ack, got {other:?}"),
        }
        drop(r);
        self.assert_first_three_unchanged().await;
    }

    /// The first three keyframes (the ones stored before any refusal) are unchanged; returns how
    /// many keyframes the session holds.
    async fn assert_first_three_unchanged(&mut self) -> usize {
        let mut after = snapshot(&mut self.client, &self.session).await;
        let n = after.keyframes.len();
        after.keyframes.truncate(3);
        after.images.truncate(3);
        after.trajectory.poses.truncate(3);
        assert_eq!(after, self.before, "stored data changed");
        n
    }

    fn next_kf(&self) -> pb::Keyframe {
        keyframe(&self.session, &self.frames[3])
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn undecodable_image_is_refused() {
    let mut fx = fixture().await;
    let mut kf = fx.next_kf();
    kf.image.truncate(kf.image.len() / 3);
    fx.refused(
        kf,
        Code::InvalidArgument,
        &["keyframe.image", "cannot be decoded"],
    )
    .await;
    let mut kf = fx.next_kf();
    kf.image = b"this is not an image".to_vec();
    fx.refused(
        kf,
        Code::InvalidArgument,
        &["keyframe.image", "neither JPEG nor PNG"],
    )
    .await;
    fx.server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn image_of_another_size_is_refused() {
    let mut fx = fixture().await;
    let img = image::load_from_memory(&fx.frames[3].jpeg)
        .unwrap()
        .resize_exact(320, 240, image::imageops::FilterType::Triangle);
    let mut jpeg = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut jpeg),
        image::ImageFormat::Jpeg,
    )
    .unwrap();
    let mut kf = fx.next_kf();
    kf.image = jpeg;
    fx.refused(
        kf,
        Code::InvalidArgument,
        &["keyframe.image", "320x240", "640x480"],
    )
    .await;
    fx.server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn non_finite_numbers_are_refused() {
    let mut fx = fixture().await;
    let mut kf = fx.next_kf();
    kf.world_from_camera.as_mut().unwrap().ty = f64::NAN;
    fx.refused(
        kf,
        Code::InvalidArgument,
        &["keyframe.world_from_camera.ty", "finite"],
    )
    .await;
    let mut kf = fx.next_kf();
    kf.timestamp = f64::INFINITY;
    fx.refused(kf, Code::InvalidArgument, &["keyframe.timestamp", "finite"])
        .await;
    let mut kf = fx.next_kf();
    kf.depth = Some(pb::keyframe::Depth::SparseDepth(pb::SparseDepth {
        points: vec![pb::DepthPoint {
            u: 10.0,
            v: 10.0,
            inverse_depth: f32::NAN,
        }],
    }));
    fx.refused(
        kf,
        Code::InvalidArgument,
        &["keyframe.sparse_depth.points[0]", "finite"],
    )
    .await;
    fx.server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn quaternion_off_unit_norm_is_refused() {
    let mut fx = fixture().await;
    let mut kf = fx.next_kf();
    kf.world_from_camera = Some(pb::Pose {
        tx: 0.0,
        ty: 0.0,
        tz: 0.0,
        qx: 0.0,
        qy: 0.0,
        qz: 0.0,
        qw: 1.002,
    });
    fx.refused(
        kf,
        Code::InvalidArgument,
        &["keyframe.world_from_camera.q", "quaternion norm is 1.002"],
    )
    .await;
    // Within tolerance is accepted.
    let mut kf = fx.next_kf();
    kf.world_from_camera = Some(pb::Pose {
        tx: 0.0,
        ty: 0.0,
        tz: 0.0,
        qx: 0.0,
        qy: 0.0,
        qz: 0.0,
        qw: 1.0005,
    });
    fx.client
        .add_keyframe(kf)
        .await
        .expect("a norm within 1e-3 of 1 is accepted");
    let mut kf = fx.next_kf();
    kf.world_from_camera = None;
    kf.keyframe_id = 99;
    let err = fx.client.add_keyframe(kf).await.unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().contains("keyframe.world_from_camera") && err.message().contains("required")
    );
    fx.server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_session_is_not_found() {
    let mut fx = fixture().await;
    let mut kf = fx.next_kf();
    kf.session_id = "no-such-session".into();
    let err = fx.client.add_keyframe(kf.clone()).await.unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    assert!(
        err.message()
            .contains("session `no-such-session` not found"),
        "{}",
        err.message()
    );
    for call in ["get", "trajectory", "keyframes", "loops"] {
        let id = "no-such-session".to_string();
        let err = match call {
            "get" => fx
                .client
                .get_session(pb::GetSessionRequest { session_id: id })
                .await
                .map(|_| ()),
            "trajectory" => fx
                .client
                .get_trajectory(pb::GetTrajectoryRequest { session_id: id })
                .await
                .map(|_| ()),
            "keyframes" => fx
                .client
                .list_keyframes(pb::ListKeyframesRequest {
                    session_id: id,
                    after_keyframe_id: None,
                    limit: 0,
                })
                .await
                .map(|_| ()),
            _ => fx
                .client
                .list_loops(pb::ListLoopsRequest { session_id: id })
                .await
                .map(|_| ()),
        }
        .unwrap_err();
        assert_eq!(err.code(), Code::NotFound, "{call}");
    }
    let http = crate::http_client::Client::new();
    let base = format!("http://{}", fx.server.http_addr);
    for path in [
        "",
        "/keyframes",
        "/trajectory",
        "/loops",
        "/keyframes/0/image",
    ] {
        let r = http
            .get(format!("{base}/v1/sessions/no-such-session{path}"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 404, "{path}");
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(v["error"]["code"], "not_found");
        assert!(
            v["error"]["message"]
                .as_str()
                .unwrap()
                .contains("no-such-session")
        );
    }
    let r = http
        .get(format!(
            "{base}/v1/sessions/{}/keyframes/77/image",
            fx.session
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    assert_eq!(snapshot(&mut fx.client, &fx.session).await, fx.before);
    fx.server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn duplicate_id_with_other_content_is_refused_and_identical_resend_is_acknowledged() {
    let mut fx = fixture().await;
    let same = keyframe(&fx.session, &fx.frames[1]);
    let ack = fx.client.add_keyframe(same).await.unwrap().into_inner();
    assert!(
        ack.duplicate,
        "an identical resend is acknowledged as a duplicate"
    );
    let mut other = keyframe(&fx.session, &fx.frames[1]);
    other.world_from_camera.as_mut().unwrap().tx += 0.001;
    let err = fx.client.add_keyframe(other).await.unwrap_err();
    assert_eq!(err.code(), Code::AlreadyExists);
    assert!(
        err.message()
            .contains(&format!("keyframe `{}/1`", fx.session)),
        "{}",
        err.message()
    );
    assert!(
        err.message().contains("different content"),
        "{}",
        err.message()
    );
    let mut other = keyframe(&fx.session, &fx.frames[1]);
    other.image = fx.frames[2].jpeg.clone();
    assert_eq!(
        fx.client.add_keyframe(other).await.unwrap_err().code(),
        Code::AlreadyExists
    );
    // Over HTTP the same conflict is 409.
    use base64::Engine;
    let body = serde_json::json!({
        "keyframe_id": 1, "timestamp": fx.frames[1].timestamp,
        "image_base64": base64::engine::general_purpose::STANDARD.encode(&fx.frames[2].jpeg),
        "world_from_camera": {"translation": [0.0, 0.0, 0.0], "rotation_xyzw": [0.0, 0.0, 0.0, 1.0]}
    });
    let r = crate::http_client::Client::new()
        .post(format!(
            "http://{}/v1/sessions/{}/keyframes",
            fx.server.http_addr, fx.session
        ))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 409);
    assert_eq!(snapshot(&mut fx.client, &fx.session).await, fx.before);
    fx.server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_message_is_refused() {
    let mut fx = fixture().await;
    let limit = loopd::config::Config::defaults()
        .unwrap()
        .server
        .max_message_bytes;
    assert_eq!(limit, 16 << 20, "the documented default limit");
    let mut kf = fx.next_kf();
    kf.image = vec![0xFF; limit + 1024];
    let err = fx.client.add_keyframe(kf.clone()).await.unwrap_err();
    assert_eq!(err.code(), Code::OutOfRange, "{}", err.message());
    assert!(
        err.message().contains("too large") && err.message().contains(&limit.to_string()),
        "{}",
        err.message()
    );
    // On the stream: keyframes before it are acknowledged, then the stream ends with the same status.
    let good = keyframe(&fx.session, &fx.frames[3]);
    let mut r = open_stream(&mut fx.client, vec![good, kf]).await;
    assert!(matches!(
        r.next().await.unwrap().unwrap().event,
        Some(Event::Ack(_))
    ));
    let err = r.next().await.unwrap().unwrap_err();
    assert_eq!(err.code(), Code::OutOfRange);
    // Over HTTP: 413.
    let body = vec![b' '; limit + 1024];
    let resp = crate::http_client::Client::new()
        .post(format!(
            "http://{}/v1/sessions/{}/keyframes",
            fx.server.http_addr, fx.session
        ))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 413);
    assert_eq!(fx.assert_first_three_unchanged().await, 4);
    fx.server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_sessions_and_parameters_are_refused() {
    let mut fx = fixture().await;
    let mut k = tum_intrinsics();
    k.fx = 0.0;
    let err = fx
        .client
        .create_session(pb::CreateSessionRequest {
            name: "x".into(),
            intrinsics: Some(k),
            map: String::new(),
            odometry_noise: None,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err.message().contains("intrinsics.fx"), "{}", err.message());
    let mut k = tum_intrinsics();
    k.distortion = vec![0.1, 0.2];
    let err = fx
        .client
        .create_session(pb::CreateSessionRequest {
            name: "x".into(),
            intrinsics: Some(k),
            map: String::new(),
            odometry_noise: None,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert!(
        err.message().contains("intrinsics.distortion"),
        "{}",
        err.message()
    );
    let err = fx
        .client
        .create_session(pb::CreateSessionRequest {
            name: "".into(),
            intrinsics: Some(tum_intrinsics()),
            map: String::new(),
            odometry_noise: None,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert!(err.message().contains("`name`"), "{}", err.message());
    let http = crate::http_client::Client::new();
    let base = format!("http://{}", fx.server.http_addr);
    let r = http
        .get(format!(
            "{base}/v1/sessions/{}/keyframes/abc/image",
            fx.session
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    let r = http
        .get(format!(
            "{base}/v1/sessions/{}/trajectory?format=csv",
            fx.session
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    assert!(r.text().await.unwrap().contains("`format`"));
    let r = http
        .post(format!("{base}/v1/sessions"))
        .json(&serde_json::json!({"name": "x"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    assert!(r.text().await.unwrap().contains("intrinsics"));
    let sessions = list_sessions(&mut fx.client).await;
    assert_eq!(
        sessions.len(),
        1,
        "no session was created by a refused request"
    );
    assert_eq!(snapshot(&mut fx.client, &fx.session).await, fx.before);
    fx.server.shutdown().await;
}
