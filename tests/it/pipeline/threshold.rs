//! The threshold state over gRPC and HTTP, across a restart.

use loopd_proto::v1 as pb;

use super::support::*;
use crate::common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn threshold_state_is_served_over_grpc_and_http_and_survives_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = in_process_config(dir.path(), "50.0");
    let server = loopd::server::start(&cfg).await.expect("start");
    let mut client = grpc(server.grpc_addr).await;
    let session = create_session(&mut client, "threshold").await.id;
    let frames = tum_frames_every(12, 30);
    stream(
        &mut client,
        frames.iter().map(|f| keyframe(&session, f)).collect(),
    )
    .await;
    let st = wait_for(&mut client, &session, 900, "the pipeline to finish", |s| {
        s.idle && s.queried + 1 >= s.keyframes
    })
    .await;
    assert_eq!(st.backend, "disk-vlad");
    assert_eq!(st.described, 30);
    let t = client
        .get_threshold(pb::GetThresholdRequest {
            session_id: session.clone(),
        })
        .await
        .expect("threshold")
        .into_inner();
    // Queries from ordinal 10 on have a candidate: 19 valid scores, 5 of them bootstrap it.
    assert_eq!(t.mode, "paper");
    assert!(t.ready, "{t:?}");
    assert_eq!(t.collected.len(), 5, "{t:?}");
    assert_eq!(t.history[0].reason, "bootstrap");
    assert!((t.history[0].value - median(&t.collected)).abs() < 1e-12);
    // The threshold never falls and is the last change.
    assert!(
        t.history.windows(2).all(|w| w[1].value > w[0].value),
        "{t:?}"
    );
    assert!((t.value - t.history.last().unwrap().value).abs() < 1e-12);
    // Each raise is the median of a window of 5 recent scores, so it lies within the score range.
    let lo = t.collected.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(t.value >= lo && t.value <= 1.0 + 1e-9, "{t:?}");

    // HTTP serves the same state.
    let url = format!(
        "http://{}/v1/sessions/{session}/threshold",
        server.http_addr
    );
    let j: serde_json::Value = crate::http_client::Client::new().get_json(&url).await;
    assert_eq!(j["mode"], "paper");
    assert_eq!(j["ready"], true);
    assert!((j["value"].as_f64().unwrap() - t.value).abs() < 1e-12);
    let collected: Vec<f64> = j["collected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(collected, t.collected);
    assert_eq!(j["history"].as_array().unwrap().len(), t.history.len());
    let missing = crate::http_client::Client::new()
        .get(format!(
            "http://{}/v1/sessions/nope/threshold",
            server.http_addr
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(missing.status(), 404);

    // A restart reads the same state back from the store.
    server.shutdown().await;
    let server = loopd::server::start(&cfg).await.expect("restart");
    let mut client = grpc(server.grpc_addr).await;
    let again = client
        .get_threshold(pb::GetThresholdRequest {
            session_id: session.clone(),
        })
        .await
        .expect("threshold after restart")
        .into_inner();
    assert_eq!(again, t);
    server.shutdown().await;
}
