//! Readiness while the pipeline's models load: the ports answer at once, health says
//! NOT_SERVING with the reason until the models are in, keyframes are stored meanwhile and
//! described afterwards; a model that cannot load stops `loopd serve` with the reason.

use std::time::{Duration, Instant};

use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use super::support::*;
use crate::common::*;

async fn health(addr: std::net::SocketAddr) -> ServingStatus {
    let channel = tonic::transport::Channel::from_shared(format!("http://{addr}"))
        .expect("an address")
        .connect()
        .await
        .expect("connect");
    let mut h = HealthClient::new(channel);
    let r = h
        .check(HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("health check")
        .into_inner();
    ServingStatus::try_from(r.status).expect("a known status")
}

/// The models load on their own thread (held 3 s here by the fault-injection delay): meanwhile
/// gRPC health is NOT_SERVING, a keyframe is acknowledged and a place query is UNAVAILABLE with
/// the reason; then health turns SERVING without waiting for the 5 s probe, and the keyframe
/// stored while loading is described.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_is_not_serving_while_the_models_load_and_keyframes_wait() {
    let dir = tempfile::tempdir().unwrap();
    let vocab = test_xfeat_vocabulary().display().to_string();
    let start = Instant::now();
    let mut server = spawn_server_with(
        dir.path(),
        0,
        &["--backend", "xfeat-vlad", "--vocabulary", &vocab],
        &[("LOOPD_FAULT_MODEL_LOAD_DELAY_MS", "3000")],
    );
    assert_eq!(health(server.grpc).await, ServingStatus::NotServing);
    let mut client = grpc(server.grpc).await;
    let session = create_session(&mut client, "loading").await.id;
    let frame = &tum_frames(1)[0];
    let ack = client
        .add_keyframe(keyframe(&session, frame))
        .await
        .expect("a keyframe is stored while the models load")
        .into_inner();
    assert!(!ack.duplicate);
    let q = client
        .query_place(loopd_proto::v1::QueryPlaceRequest {
            map: session.clone(),
            image: frame.jpeg.clone(),
            intrinsics: Some(tum_intrinsics()),
            top_k: 3,
            ..Default::default()
        })
        .await
        .expect_err("a place query needs the models");
    assert_eq!(q.code(), tonic::Code::Unavailable, "{q:?}");
    assert!(q.message().contains("loading"), "{q:?}");
    assert!(
        start.elapsed() < Duration::from_secs(3),
        "the checks above ran after the models loaded; the test proved nothing"
    );
    let serving = loop {
        let s = health(server.grpc).await;
        if s == ServingStatus::Serving || start.elapsed() > Duration::from_secs(60) {
            break s;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(serving, ServingStatus::Serving);
    let st = wait_for(
        &mut client,
        &session,
        60,
        "the keyframe to be described",
        |s| s.described == 1,
    )
    .await;
    assert!(st.descriptor_model.starts_with("xfeat-vlad"), "{st:?}");
    server.child.kill().unwrap();
    server.child.wait().unwrap();
}

/// A vocabulary that is not one: the server listens, then stops with an error that names it.
#[test]
fn a_model_that_cannot_load_stops_the_server_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("not-a-vocabulary.safetensors");
    std::fs::write(&bad, b"this is not a safetensors file").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_loopd"))
        .args([
            "serve",
            "--grpc-addr",
            "127.0.0.1:0",
            "--http-addr",
            "127.0.0.1:0",
        ])
        .args(["--backend", "xfeat-vlad", "--vocabulary"])
        .arg(&bad)
        .arg("--data-dir")
        .arg(dir.path().join("data"))
        .env("LOOPD_LOG", "warn")
        .output()
        .expect("run loopd serve");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "loopd serve kept running or exited 0: {stderr}"
    );
    assert!(
        stderr.contains("cannot start the loop-closure pipeline")
            && stderr.contains("not-a-vocabulary.safetensors"),
        "{stderr}"
    );
}
