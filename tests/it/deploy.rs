//! The deployment files (deploy/) against the server they deploy: the Grafana dashboard queries
//! only metric names that a live `/metrics` exports, from the data source that compose
//! provisions. (The manifests themselves are validated by tools/check-deploy.sh.)

use std::collections::BTreeSet;
use std::path::PathBuf;

use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use tonic::transport::Channel;

fn deploy_file(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("deploy")
        .join(rel)
}

fn dashboard() -> serde_json::Value {
    let path = deploy_file("monitoring/grafana/dashboards/loopd.json");
    serde_json::from_str(&std::fs::read_to_string(&path).expect("dashboard file"))
        .expect("the dashboard is JSON")
}

/// Every `expr` of the dashboard's targets.
fn exprs(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                match (k.as_str(), v) {
                    ("expr", serde_json::Value::String(s)) => out.push(s.clone()),
                    _ => exprs(v, out),
                }
            }
        }
        serde_json::Value::Array(a) => a.iter().for_each(|v| exprs(v, out)),
        _ => {}
    }
}

/// The `loopd_*` identifiers of a PromQL expression (metric names; label names and functions
/// never start with `loopd_`, and `$__rate_interval` is a Grafana variable).
fn metric_names(expr: &str) -> Vec<String> {
    let mut names = Vec::new();
    let mut cur = String::new();
    let mut prev_dollar = false;
    for c in expr.chars().chain(std::iter::once(' ')) {
        if c.is_ascii_alphanumeric() || c == '_' || c == ':' {
            cur.push(c);
            continue;
        }
        if !prev_dollar && cur.starts_with("loopd_") {
            names.push(cur.clone());
        }
        prev_dollar = c == '$';
        cur.clear();
    }
    names
}

/// Sample names in a Prometheus / OpenMetrics text exposition (`name{labels} value`).
fn exported_samples(text: &str) -> BTreeSet<String> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .filter_map(|l| l.split(['{', ' ']).next())
        .map(str::to_string)
        .collect()
}

/// The dashboard against a live exposition: `server` has served a pipeline with loops and an
/// optimisation (the caller's doing); a refused keyframe is sent here so that the rejection
/// counter has a series too.
pub async fn check_dashboard_against(
    http_addr: std::net::SocketAddr,
    client: &mut LoopClosureClient<Channel>,
) {
    let refused = client
        .add_keyframe(pb::Keyframe {
            session_id: "no-such-session".into(),
            ..Default::default()
        })
        .await;
    assert!(refused.is_err(), "an empty keyframe was accepted");
    let text = crate::http_client::Client::new()
        .get_text(format!("http://{http_addr}/metrics"))
        .await;
    let exported = exported_samples(&text);
    let mut all = Vec::new();
    exprs(&dashboard(), &mut all);
    assert!(all.len() >= 8, "the dashboard has {} queries", all.len());
    let mut used = BTreeSet::new();
    for e in &all {
        let names = metric_names(e);
        assert!(!names.is_empty(), "query `{e}` reads no loopd metric");
        for n in names {
            assert!(
                exported.contains(&n),
                "the dashboard queries `{n}` (in `{e}`), which /metrics does not export; it \
                 exports {exported:?}"
            );
            used.insert(n);
        }
    }
    // What the issue asks the dashboard to show, by the metric that carries it.
    for needed in [
        "loopd_keyframes_stored_total",                 // ingest rate
        "loopd_pipeline_stage_duration_seconds_bucket", // stage latencies, optimisation time
        "loopd_pipeline_backlog_keyframes",             // queue depths
        "loopd_loops_total",                            // loops accepted / rejected
        "loopd_session_backlog_keyframes",              // per-session lag
    ] {
        assert!(used.contains(needed), "the dashboard shows no `{needed}`");
    }
    eprintln!(
        "dashboard: {} queries over {} metric names, all exported",
        all.len(),
        used.len()
    );
}

#[test]
fn promql_metric_names_are_found() {
    assert_eq!(
        metric_names(
            r#"histogram_quantile(0.95, sum by (le, stage) (rate(loopd_a_bucket{stage="optimise"}[$__rate_interval]))) / loopd_b"#
        ),
        ["loopd_a_bucket", "loopd_b"]
    );
    assert_eq!(
        exported_samples("# TYPE x counter\nloopd_x_total 3\nloopd_y{a=\"b\"} 1\n"),
        BTreeSet::from(["loopd_x_total".to_string(), "loopd_y".to_string()])
    );
}

/// The dashboard reads the data source that compose's Grafana provisions, and the provisioning
/// loads the folder compose mounts the dashboard into.
#[test]
fn dashboard_data_source_is_the_provisioned_one() {
    let d = dashboard();
    let provisioned = std::fs::read_to_string(deploy_file(
        "monitoring/grafana/provisioning/datasources/prometheus.yaml",
    ))
    .unwrap();
    let uid = provisioned
        .lines()
        .find_map(|l| l.trim().strip_prefix("uid:"))
        .map(|s| s.trim().to_string())
        .expect("the provisioned data source has a uid");
    let panels = d["panels"].as_array().expect("panels");
    for p in panels {
        assert_eq!(p["datasource"]["uid"], uid.as_str(), "panel {}", p["title"]);
        for t in p["targets"].as_array().expect("targets") {
            assert_eq!(t["datasource"]["uid"], uid.as_str(), "panel {}", p["title"]);
        }
    }
    let compose = std::fs::read_to_string(deploy_file("compose.yaml")).unwrap();
    let providers = std::fs::read_to_string(deploy_file(
        "monitoring/grafana/provisioning/dashboards/loopd.yaml",
    ))
    .unwrap();
    assert!(compose.contains("./monitoring/grafana/dashboards:/var/lib/grafana/dashboards"));
    assert!(providers.contains("path: /var/lib/grafana/dashboards"));
}

fn loopd() -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_loopd"));
    c.env_remove("LOOPD_CONFIG").env("LOOPD_LOG", "warn");
    c
}

/// Starts `loopd serve` on `dir` with `args`; returns the child and its HTTP address.
fn serve(dir: &std::path::Path, args: &[&str]) -> (std::process::Child, std::net::SocketAddr) {
    use std::io::BufRead;
    let mut child = loopd()
        .args(["serve", "--backend", "none", "--grpc-addr", "127.0.0.1:0"])
        .args(["--http-addr", "127.0.0.1:0"])
        .arg("--data-dir")
        .arg(dir)
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn loopd");
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .expect("listening line");
    let v: serde_json::Value = serde_json::from_str(&line).expect("listening JSON");
    (child, v["http"].as_str().unwrap().parse().unwrap())
}

fn healthcheck(args: &[&str]) -> std::process::Output {
    loopd()
        .arg("healthcheck")
        .args(args)
        .output()
        .expect("run loopd healthcheck")
}

/// `loopd healthcheck` (the image's HEALTHCHECK and the Kubernetes readiness probe): healthy over
/// TLS with the served certificate pinned, refused when another certificate is pinned, and
/// failing with the reason once the server is gone.
#[test]
fn healthcheck_probes_the_local_server_over_tls() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let served = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let other = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let cert = write("tls.crt", &served.cert.pem());
    let key = write("tls.key", &served.signing_key.serialize_pem());
    let other_cert = write("other.crt", &other.cert.pem());
    let data = dir.path().join("data");
    let (mut child, http) = serve(&data, &["--tls-cert", &cert, "--tls-key", &key]);
    let addr = format!("0.0.0.0:{}", http.port()); // as in a container: probed on 127.0.0.1
    let ok = healthcheck(&["--http-addr", &addr, "--tls-cert", &cert, "--tls-key", &key]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let live = healthcheck(&[
        "--live",
        "--http-addr",
        &addr,
        "--tls-cert",
        &cert,
        "--tls-key",
        &key,
    ]);
    assert!(
        live.status.success(),
        "{}",
        String::from_utf8_lossy(&live.stderr)
    );
    let pinned_other = healthcheck(&[
        "--http-addr",
        &addr,
        "--tls-cert",
        &other_cert,
        "--tls-key",
        &key,
    ]);
    assert!(
        !pinned_other.status.success(),
        "another pinned certificate passed"
    );
    assert!(
        String::from_utf8_lossy(&pinned_other.stderr).contains("TLS handshake"),
        "{}",
        String::from_utf8_lossy(&pinned_other.stderr)
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let gone = healthcheck(&["--http-addr", &addr, "--tls-cert", &cert, "--tls-key", &key]);
    assert!(!gone.status.success());
    let err = String::from_utf8_lossy(&gone.stderr);
    assert!(err.contains("is loopd serving there?"), "{err}");
}

/// `loopd token import` (the Kubernetes init container): a value from `loopd token generate`
/// authenticates once imported, importing it again changes nothing, and the same id with
/// another role or another secret is refused without touching what is stored.
#[test]
fn token_import_is_idempotent_and_refuses_conflicts() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let out = loopd().args(["token", "generate"]).output().unwrap();
    assert!(out.status.success());
    let value = String::from_utf8(out.stdout).unwrap().trim().to_string();
    let file = dir.path().join("admin");
    std::fs::write(&file, format!("{value}\n")).unwrap();
    let import = |role: &str, file: &std::path::Path| {
        loopd()
            .args([
                "token",
                "import",
                "--role",
                role,
                "--name",
                "k8s-admin",
                "--file",
            ])
            .arg(file)
            .arg("--data-dir")
            .arg(&data)
            .output()
            .unwrap()
    };
    let first = import("admin", &file);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert!(String::from_utf8_lossy(&first.stderr).starts_with("imported admin token"));
    let again = import("admin", &file);
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(String::from_utf8_lossy(&again.stderr).starts_with("already stored:"));
    let as_viewer = import("viewer", &file);
    assert!(
        !as_viewer.status.success(),
        "the same id re-imported as a viewer"
    );
    let other_secret = dir.path().join("forged");
    let forged = format!(
        "{}{}",
        &value[..value.len() - 1],
        if value.ends_with('0') { '1' } else { '0' }
    );
    std::fs::write(&other_secret, &forged).unwrap();
    let forged_import = import("admin", &other_secret);
    assert!(
        !forged_import.status.success(),
        "the same id with another secret was stored"
    );
    assert!(String::from_utf8_lossy(&forged_import.stderr).contains("another secret"));
    let list = loopd()
        .args(["token", "list", "--json", "--data-dir"])
        .arg(&data)
        .output()
        .unwrap();
    let tokens: serde_json::Value = serde_json::from_slice(&list.stdout).unwrap();
    assert_eq!(tokens["tokens"].as_array().unwrap().len(), 1, "{tokens}");
    assert_eq!(tokens["tokens"][0]["role"], "admin");

    // The imported value is a working admin token; the forged one is not.
    let (mut child, http) = serve(&data, &[]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let status = |token: &str| {
        let token = token.to_string();
        rt.block_on(async move {
            crate::http_client::Client::new()
                .get(format!("http://{http}/v1/tokens"))
                .header("authorization", &format!("Bearer {token}"))
                .send()
                .await
                .unwrap()
                .status()
                .as_u16()
        })
    };
    assert_eq!(status(&value), 200);
    assert_eq!(status(&forged), 401);
    child.kill().unwrap();
    child.wait().unwrap();
}
