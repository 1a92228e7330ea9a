//! Admission limits over the wire: a robot streaming over its keyframe rate is refused with
//! RESOURCE_EXHAUSTED and a retry hint, `loopd-client`'s link waits and resends, and every
//! keyframe ends up stored exactly once; over HTTP the same limit answers 429 with Retry-After;
//! a token's stream cap refuses one stream too many.

use std::time::Duration;

use loopd::auth::{NewToken, Role};
use loopd::store::Store;
use loopd_client::link::stream::{LinkConfig, run};
use loopd_client::link::{ConnectArgs, Target};
use loopd_proto::v1 as pb;

use crate::common;
use crate::http_client::Client as Http;

fn robot_token(dir: &std::path::Path) -> String {
    let store = Store::open(dir).unwrap();
    loopd::service::issue_token(
        &store,
        NewToken {
            name: "robot".into(),
            role: Role::Robot,
            maps: vec!["lab".into()],
            expires_at: None,
        },
    )
    .unwrap()
    .token
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_over_its_rate_is_slowed_down_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let token = robot_token(dir.path());
    let mut c = common::config(dir.path());
    c.server.limits.keyframes_per_second = 10;
    c.server.limits.keyframe_burst = 3;
    c.server.limits.max_streams_per_token = 1;
    let server = loopd::server::start(&c).await.unwrap();
    let target = Target::new(
        &format!("http://{}", server.grpc_addr),
        &ConnectArgs {
            token: Some(token.clone()),
            ..Default::default()
        },
    )
    .unwrap();
    let mut client = loopd_client::link::connect(&target, Duration::from_secs(2))
        .await
        .unwrap();
    let session = client
        .create_session(pb::CreateSessionRequest {
            name: "fast".into(),
            intrinsics: Some(common::tum_intrinsics()),
            map: "lab".into(),
            odometry_noise: None,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .id;

    // 30 keyframes as fast as the link sends them (8 in flight) against 10/s with a burst of 3.
    let frames = common::tum_frames(30);
    let (kf_tx, kf_rx) = tokio::sync::mpsc::channel(8);
    let (ev_tx, mut ev_rx) = tokio::sync::mpsc::channel(1024);
    tokio::spawn(async move { while ev_rx.recv().await.is_some() {} });
    let config = LinkConfig {
        session_id: session.clone(),
        max_in_flight: 8,
        reconnect_deadline: Duration::from_secs(10),
    };
    let link = tokio::spawn(run(target.clone(), config, kf_rx, ev_tx));
    // While the link's stream is open, a second stream of the same token is refused.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let second = client
        .stream_keyframes(tokio_stream::iter(Vec::<pb::StreamKeyframesRequest>::new()))
        .await;
    assert_eq!(
        second.err().map(|s| s.code()),
        Some(tonic::Code::ResourceExhausted),
        "a second stream over max_streams_per_token = 1"
    );
    for f in &frames {
        kf_tx
            .send(loopd_client::link::stream::Outgoing::Keyframe(
                common::keyframe(&session, f),
            ))
            .await
            .unwrap();
    }
    drop(kf_tx);
    let stats = tokio::time::timeout(Duration::from_secs(60), link)
        .await
        .expect("the link finishes")
        .unwrap()
        .unwrap();
    assert!(stats.rate_limited > 0, "the rate never bit: {stats:?}");
    assert_eq!(stats.acknowledged, 30, "{stats:?}");
    assert_eq!(stats.rejected, 0, "{stats:?}");
    let mut plain = common::grpc(server.grpc_addr).await;
    let mut req = tonic::Request::new(pb::ListKeyframesRequest {
        session_id: session.clone(),
        ..Default::default()
    });
    req.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    let ids: Vec<u64> = plain
        .list_keyframes(req)
        .await
        .unwrap()
        .into_inner()
        .keyframes
        .iter()
        .map(|k| k.keyframe_id)
        .collect();
    assert_eq!(ids, frames.iter().map(|f| f.index).collect::<Vec<_>>());

    // HTTP: the bucket is empty right after the stream; a quick burst meets 429 + Retry-After.
    let http = Http::new();
    use base64::Engine;
    let mut limited = None;
    for f in common::tum_frames(40).iter().skip(30) {
        let p = f.pose;
        let r = http
            .post(format!(
                "http://{}/v1/sessions/{session}/keyframes",
                server.http_addr
            ))
            .header("authorization", &format!("Bearer {token}"))
            .json(&serde_json::json!({
                "keyframe_id": f.index, "timestamp": f.timestamp,
                "image_base64": base64::engine::general_purpose::STANDARD.encode(&f.jpeg),
                "world_from_camera": {"translation": [p.tx, p.ty, p.tz], "rotation_xyzw": [p.qx, p.qy, p.qz, p.qw]},
            }))
            .send()
            .await
            .unwrap();
        if r.status().as_u16() == 429 {
            limited = Some(r.headers().get("retry-after").cloned());
            break;
        }
        assert_eq!(r.status().as_u16(), 201);
    }
    let retry = limited.expect("10 keyframes at once over HTTP never met the limit");
    assert_eq!(retry.unwrap().to_str().unwrap(), "1");
    let metrics = http
        .get_text(format!("http://{}/metrics", server.http_addr))
        .await;
    assert!(
        metrics.contains("loopd_requests_limited_total{reason=\"keyframes\"}"),
        "{metrics}"
    );
    server.shutdown().await;
}
