//! Real HTTP responses against the schemas of the OpenAPI document: every property a response
//! has is documented, every documented property is there (or declared `nullable`), and each
//! value has the documented type and enum value. A field renamed in the code or in the document
//! fails here.

use base64::Engine;
use serde_json::{Value, json};

use crate::common::*;

/// The document with `$ref`s resolved on demand.
struct Spec(Value);

impl Spec {
    fn load() -> Self {
        Spec(serde_json::from_str(loopd::api::http::OPENAPI_JSON).expect("valid JSON"))
    }

    fn resolve<'a>(&'a self, schema: &'a Value) -> &'a Value {
        match schema.get("$ref").and_then(Value::as_str) {
            Some(r) => {
                let name = r
                    .strip_prefix("#/components/schemas/")
                    .unwrap_or_else(|| panic!("unsupported $ref {r}"));
                &self.0["components"]["schemas"][name]
            }
            None => schema,
        }
    }

    /// The JSON schema of `method path`'s `status` response.
    fn response(&self, method: &str, path: &str, status: u16) -> &Value {
        let s = &self.0["paths"][path][method]["responses"][status.to_string()]["content"]["application/json"]
            ["schema"];
        assert!(
            s.is_object(),
            "{method} {path} documents no JSON {status} response"
        );
        s
    }

    /// Checks `v` against `schema`, naming the JSON path of the first mismatch.
    fn check(&self, schema: &Value, v: &Value, at: &str) {
        let schema = self.resolve(schema);
        if let Some(all) = schema.get("allOf").and_then(Value::as_array) {
            if v.is_null() && schema["nullable"] == json!(true) {
                return;
            }
            for s in all {
                self.check(s, v, at);
            }
            return;
        }
        if v.is_null() {
            assert!(
                schema["nullable"] == json!(true),
                "{at} is null, the document does not declare it nullable"
            );
            return;
        }
        let ty = schema["type"].as_str().unwrap_or("object");
        let ok = match ty {
            "object" => v.is_object(),
            "array" => v.is_array(),
            "string" => v.is_string(),
            "number" => v.is_number(),
            "integer" => v.is_u64() || v.is_i64(),
            "boolean" => v.is_boolean(),
            other => panic!("unsupported schema type {other} at {at}"),
        };
        assert!(ok, "{at} = {v} is not of the documented type {ty}");
        if let Some(choices) = schema.get("enum").and_then(Value::as_array) {
            assert!(choices.contains(v), "{at} = {v} is not one of {choices:?}");
        }
        if let (Some(items), Some(values)) = (schema.get("items"), v.as_array()) {
            for (i, x) in values.iter().enumerate() {
                self.check(items, x, &format!("{at}[{i}]"));
            }
        }
        if ty == "object"
            && let Some(props) = schema.get("properties").and_then(Value::as_object)
        {
            let obj = v.as_object().unwrap();
            for key in obj.keys() {
                assert!(props.contains_key(key), "{at}.{key} is not documented");
            }
            for (key, s) in props {
                let value = obj.get(key).unwrap_or_else(|| {
                    panic!("{at}.{key} is documented but missing from the response")
                });
                self.check(s, value, &format!("{at}.{key}"));
            }
        }
    }
}

async fn call(
    req: crate::http_client::RequestBuilder,
    spec: &Spec,
    method: &str,
    path: &str,
) -> Value {
    let resp = req.send().await.unwrap();
    let status = resp.status().as_u16();
    let body: Value = resp.json().await.unwrap();
    spec.check(
        spec.response(method, path, status),
        &body,
        &format!("{method} {path}"),
    );
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_json_response_matches_its_documented_schema() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let base = format!("http://{}", server.http_addr);
    let http = crate::http_client::Client::new();
    let spec = Spec::load();
    let created = call(
        http.post(format!("{base}/v1/sessions")).json(&json!({
            "name": "contract",
            "intrinsics": {"fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3,
                           "distortion": [0.26, -0.95, -0.005, 0.003, 1.16],
                           "width": 640, "height": 480},
            "odometry_noise": {"translation": 1.3, "rotation_rad": 0.025, "log_scale": 0.01}
        })),
        &spec,
        "post",
        "/v1/sessions",
    )
    .await;
    let id = created["id"].as_str().unwrap().to_string();
    let frames = tum_frames(2);
    for (k, f) in frames.iter().enumerate() {
        let body = json!({
            "keyframe_id": k,
            "timestamp": f.timestamp,
            "image_base64": base64::engine::general_purpose::STANDARD.encode(&f.jpeg),
            "world_from_camera": {"translation": [0.1 * k as f64, 0.0, 0.0],
                                  "rotation_xyzw": [0.0, 0.0, 0.0, 1.0]},
            "sparse_depth": [{"u": 10.0, "v": 20.0, "inverse_depth": 0.5}]
        });
        let path = "/v1/sessions/{id}/keyframes";
        let url = format!("{base}/v1/sessions/{id}/keyframes");
        call(http.post(&url).json(&body), &spec, "post", path).await;
    }
    for path in [
        "/v1/sessions",
        "/v1/sessions/{id}",
        "/v1/sessions/{id}/keyframes",
        "/v1/sessions/{id}/trajectory",
        "/v1/sessions/{id}/loops",
        "/v1/sessions/{id}/threshold",
        "/v1/sessions/{id}/pipeline",
        "/v1/maps/{id}",
    ] {
        let url = format!("{base}{}", path.replace("{id}", &id));
        call(http.get(url), &spec, "get", path).await;
    }
    // Errors have the documented error body too.
    let url = format!("{base}/v1/sessions/nope");
    call(http.get(url), &spec, "get", "/v1/sessions/{id}").await;
    let body = json!({"map": id, "image_base64": ""});
    call(
        http.post(format!("{base}/v1/query")).json(&body),
        &spec,
        "post",
        "/v1/query",
    )
    .await;
    // Maps: create (and again: the conflict's error body), list, update, move a session into
    // it, delete.
    let map = json!({"name": "contract-map", "metadata": {"site": "lab"}});
    call(
        http.post(format!("{base}/v1/maps")).json(&map),
        &spec,
        "post",
        "/v1/maps",
    )
    .await;
    call(
        http.post(format!("{base}/v1/maps")).json(&map),
        &spec,
        "post",
        "/v1/maps",
    )
    .await;
    call(
        http.get(format!("{base}/v1/maps")),
        &spec,
        "get",
        "/v1/maps",
    )
    .await;
    let second = call(
        http.post(format!("{base}/v1/sessions")).json(&json!({
            "name": "moved",
            "intrinsics": {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "distortion": [],
                           "width": 640, "height": 480}
        })),
        &spec,
        "post",
        "/v1/sessions",
    )
    .await;
    let moved = second["id"].as_str().unwrap();
    call(
        http.post(format!("{base}/v1/sessions/{moved}/move"))
            .json(&json!({"map": "contract-map"})),
        &spec,
        "post",
        "/v1/sessions/{id}/move",
    )
    .await;
    call(
        http.patch(format!("{base}/v1/maps/contract-map"))
            .json(&json!({"metadata": {}})),
        &spec,
        "patch",
        "/v1/maps/{id}",
    )
    .await;
    call(
        http.get(format!("{base}/v1/maps/contract-map")),
        &spec,
        "get",
        "/v1/maps/{id}",
    )
    .await;
    let other = json!({"name": "contract-map-2"});
    call(
        http.post(format!("{base}/v1/maps")).json(&other),
        &spec,
        "post",
        "/v1/maps",
    )
    .await;
    call(
        http.post(format!("{base}/v1/maps/contract-map/merge"))
            .json(&json!({"from": "contract-map-2"})),
        &spec,
        "post",
        "/v1/maps/{id}/merge",
    )
    .await;
    call(
        http.delete(format!("{base}/v1/maps/contract-map?vacuum=true")),
        &spec,
        "delete",
        "/v1/maps/{id}",
    )
    .await;
    call(
        http.delete(format!("{base}/v1/maps/contract-map")),
        &spec,
        "delete",
        "/v1/maps/{id}",
    )
    .await;
    let url = format!("{base}/v1/sessions/{id}");
    call(http.delete(url), &spec, "delete", "/v1/sessions/{id}").await;
    server.shutdown().await;
}
