//! The HTTP API's own contract: the OpenAPI document lists exactly the routes served, health and
//! metrics answer, and the metrics count what happened.

use std::collections::BTreeSet;

use crate::common::*;

#[test]
fn openapi_document_lists_exactly_the_served_routes() {
    let doc: serde_json::Value =
        serde_json::from_str(loopd::api::http::OPENAPI_JSON).expect("valid JSON");
    assert_eq!(doc["openapi"].as_str().unwrap().chars().next(), Some('3'));
    let mut documented = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            documented.insert((method.clone(), path.clone()));
        }
    }
    let served: BTreeSet<(String, String)> = loopd::api::http::ROUTES
        .iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    assert_eq!(documented, served);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_openapi_and_metrics_answer_and_count() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let base = format!("http://{}", server.http_addr);
    let http = crate::http_client::Client::new();
    assert_eq!(http.get_text(format!("{base}/healthz")).await, "ok\n");
    let doc: serde_json::Value = http.get_json(format!("{base}/v1/openapi.json")).await;
    assert!(doc["paths"]["/v1/sessions/{id}/trajectory"].is_object());

    let mut client = grpc(server.grpc_addr).await;
    let session = create_session(&mut client, "metrics").await.id;
    let frames = tum_frames(3);
    for f in &frames {
        client.add_keyframe(keyframe(&session, f)).await.unwrap();
    }
    client
        .add_keyframe(keyframe(&session, &frames[0]))
        .await
        .unwrap(); // duplicate
    let mut bad = keyframe(&session, &frames[0]);
    bad.keyframe_id = 50;
    bad.image.truncate(10);
    client.add_keyframe(bad).await.unwrap_err();
    let mut unknown = keyframe(&session, &frames[0]);
    unknown.session_id = "nope".into();
    client.add_keyframe(unknown).await.unwrap_err();

    let m = http.get_text(format!("{base}/metrics")).await;
    let value = |name: &str| -> f64 {
        m.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("metric {name} missing in\n{m}"))
    };
    assert_eq!(value("loopd_keyframes_received_total"), 6.0);
    assert_eq!(value("loopd_keyframes_stored_total"), 3.0);
    assert_eq!(value("loopd_keyframes_duplicate_total"), 1.0);
    assert_eq!(
        value("loopd_keyframes_rejected_total{reason=\"invalid_argument\"}"),
        1.0
    );
    assert_eq!(
        value("loopd_keyframes_rejected_total{reason=\"not_found\"}"),
        1.0
    );
    assert!(
        m.contains("loopd_request_duration_seconds_count{api=\"grpc\",method=\"AddKeyframe\"} 6"),
        "{m}"
    );
    assert!(m.contains("loopd_streams_active"));
    server.shutdown().await;
}

/// `/livez` answers while the process runs; `/readyz` (and `/healthz`) turn 503 with the reason
/// once the server stops taking work; a server beyond loopback without TLS or tokens refuses to
/// start and says how to fix it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readiness_follows_shutdown_and_an_exposed_server_refuses_to_start_insecure() {
    let dir = tempfile::tempdir().unwrap();
    let server = crate::common::start(dir.path()).await;
    let http = crate::http_client::Client::new();
    let base = format!("http://{}", server.http_addr);
    for p in ["/livez", "/readyz", "/healthz"] {
        let r = http.get(format!("{base}{p}")).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "{p}");
    }
    server.service.begin_shutdown();
    let r = http.get(format!("{base}/readyz")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 503);
    assert!(r.text().await.unwrap().contains("shutting down"));
    let r = http.get(format!("{base}/livez")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    server.shutdown().await;

    let mut c = crate::common::config(dir.path());
    c.server.grpc_addr = "0.0.0.0:0".parse().unwrap();
    let e = match loopd::server::start(&c).await {
        Err(e) => e.to_string(),
        Ok(_) => panic!("started on 0.0.0.0 without TLS or tokens"),
    };
    assert!(
        e.contains("--insecure") && e.contains("loopd token create"),
        "{e}"
    );
}
