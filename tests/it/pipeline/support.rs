//! Helpers of the pipeline tests: the test vocabulary and whitening (made once per run), the
//! configuration, streaming, and waiting for the pipeline.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use loopd_proto::v1 as pb;
use pb::loop_closure_client::LoopClosureClient;
use pb::stream_keyframes_request::Item;
use tokio_stream::StreamExt;
use tonic::transport::Channel;

use crate::common::*;

/// `loopd vocab build --backend BACKEND --clusters 16 --every 20 ARGS` on Gardens Point
/// day_right, into `out`.
fn build_vocabulary(backend: &str, args: &[&str], out: &Path) {
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_loopd"))
        .args([
            "vocab",
            "build",
            "--backend",
            backend,
            "--clusters",
            "16",
            "--every",
            "20",
        ])
        .args(args)
        .arg("--images")
        .arg(shared_data().join("gardens_point_walking/day_right"))
        .arg("--out")
        .arg(out)
        .env("LOOPD_LOG", "warn")
        .status()
        .expect("run loopd vocab build");
    assert!(
        status.success(),
        "loopd vocab build --backend {backend} failed"
    );
}

/// A 16-centre disk-vlad vocabulary trained once per test run on every 20th Gardens Point
/// day_right image.
pub fn test_vocabulary() -> &'static Path {
    static VOCAB: OnceLock<PathBuf> = OnceLock::new();
    VOCAB.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("loopd-test-vocab-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("disk-vlad-16.safetensors");
        build_vocabulary("disk-vlad", &["--disk-max-side", "320"], &out);
        out
    })
}

/// A 16-centre xfeat-vlad vocabulary (64-D centres) trained once per test run on every 20th
/// Gardens Point day_right image.
pub fn test_xfeat_vocabulary() -> &'static Path {
    static VOCAB: OnceLock<PathBuf> = OnceLock::new();
    VOCAB.get_or_init(|| {
        let out = test_vocabulary().with_file_name("xfeat-vlad-16.safetensors");
        build_vocabulary("xfeat-vlad", &[], &out);
        out
    })
}

/// A 24-D PCA-whitening of the test vocabulary's 2048-D disk-vlad descriptors, fitted once per
/// test run by `loopd vocab whiten` on every 4th Gardens Point night_right image (a traversal the
/// tests that use it do not stream).
pub fn test_whitening() -> &'static Path {
    static PCA: OnceLock<PathBuf> = OnceLock::new();
    PCA.get_or_init(|| {
        let out = test_vocabulary().with_file_name("disk-vlad-16-pca24.bin");
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_loopd"))
            .args(["vocab", "whiten", "--backend", "disk-vlad", "--vocab"])
            .arg(test_vocabulary())
            .args([
                "--dim",
                "24",
                "--every",
                "4",
                "--disk-max-side",
                "320",
                "--images",
            ])
            .arg(shared_data().join("gardens_point_walking/night_right"))
            .arg("--out")
            .arg(&out)
            .env("LOOPD_LOG", "warn")
            .status()
            .expect("run loopd vocab whiten");
        assert!(status.success(), "loopd vocab whiten failed");
        out
    })
}

/// Pipeline settings small enough for CI.
pub fn pipeline_args(suppression: &str) -> Vec<String> {
    vec![
        "--config".into(),
        test_config_file(suppression).display().to_string(),
    ]
}

pub fn test_config_text(suppression: &str) -> String {
    format!(
        r#"
[pipeline]
backend = "disk-vlad"
vocabulary = "{}"
temporal_exclusion = 10
temporal_exclusion_secs = 0.0
consecutive_hits = 1
suppression_radius = {suppression}
suppression_radius_secs = 0.0
query_delay = 1
[pipeline.threshold]
mode = "paper"
bootstrap = 5
[pipeline.verification]
# Two keyframes on each side (DPV-SLAM's triplet is 1): runs the worker's chaining of odometry
# relatives to the farther neighbours.
neighbours = 2
"#,
        test_vocabulary().display()
    )
}

pub fn test_config_file(suppression: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!(
        "loopd-test-pipeline-{}-{suppression}.toml",
        std::process::id()
    ));
    std::fs::write(&p, test_config_text(suppression)).unwrap();
    p
}

pub fn in_process_config(dir: &Path, suppression: &str) -> loopd::config::Config {
    let mut c = config(dir);
    let file = test_config_file(suppression);
    let loaded = loopd::config::Config::load(Some(&file)).expect("test config parses");
    c.pipeline = loaded.pipeline;
    c
}

pub async fn stream(client: &mut LoopClosureClient<Channel>, kfs: Vec<pb::Keyframe>) {
    let n = kfs.len();
    let msgs: Vec<_> = kfs
        .into_iter()
        .map(|k| pb::StreamKeyframesRequest {
            item: Some(Item::Keyframe(k)),
        })
        .collect();
    let mut r = client
        .stream_keyframes(tokio_stream::iter(msgs))
        .await
        .expect("stream")
        .into_inner();
    let mut acked = 0;
    while acked < n {
        match r.next().await {
            Some(Ok(m)) => {
                if let Some(pb::stream_keyframes_response::Event::Ack(_)) = m.event {
                    acked += 1;
                }
            }
            other => panic!("stream ended after {acked}/{n} acks: {other:?}"),
        }
    }
}

pub async fn status(client: &mut LoopClosureClient<Channel>, s: &str) -> pb::PipelineStatus {
    client
        .get_pipeline_status(pb::GetPipelineStatusRequest {
            session_id: s.into(),
        })
        .await
        .expect("pipeline status")
        .into_inner()
}

/// Waits until `done` holds for the session's status (panics after `secs`).
pub async fn wait_for(
    client: &mut LoopClosureClient<Channel>,
    s: &str,
    secs: u64,
    what: &str,
    done: impl Fn(&pb::PipelineStatus) -> bool,
) -> pb::PipelineStatus {
    let t = Instant::now();
    loop {
        let st = status(client, s).await;
        if done(&st) {
            return st;
        }
        assert!(
            t.elapsed() < Duration::from_secs(secs),
            "timed out waiting for {what}: {st:?}"
        );
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

pub async fn list_loops(client: &mut LoopClosureClient<Channel>, s: &str) -> Vec<pb::Loop> {
    client
        .list_loops(pb::ListLoopsRequest {
            session_id: s.into(),
        })
        .await
        .expect("list loops")
        .into_inner()
        .loops
}

/// The raw 16-bit depth PNG of a fr1_rpy frame (the first 170 frames have one).
pub fn tum_depth_png(timestamp: f64) -> Option<Vec<u8>> {
    let root = shared_data().join("tum_fr1_rpy");
    let text = std::fs::read_to_string(root.join("associations.txt")).expect("associations.txt");
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let t: f64 = f.first()?.parse().ok()?;
            ((t - timestamp).abs() < 1e-4).then(|| f.get(3).map(|s| s.to_string()))?
        })
        .next()
        .map(|file| std::fs::read(root.join(file)).expect("depth png"))
}

pub fn iso(p: &pb::Pose) -> nalgebra::Isometry3<f64> {
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(p.tx, p.ty, p.tz),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            p.qw, p.qx, p.qy, p.qz,
        )),
    )
}

/// Translation (same units) and rotation (degrees) between two rigid transforms.
pub fn iso_error(a: &nalgebra::Isometry3<f64>, b: &nalgebra::Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (d.translation.vector.norm(), d.rotation.angle().to_degrees())
}

/// Keyframes 0..n of fr1_rpy at their true poses, then `aliases` keyframes that repeat the
/// images of the first ones at poses shifted by 3 m: the same-looking place, elsewhere.
pub fn aliased_keyframes(
    session: &str,
    n: usize,
    aliases: usize,
) -> (Vec<pb::Keyframe>, Vec<pb::Pose>) {
    let frames = tum_frames_every(6, n);
    let mut kfs: Vec<pb::Keyframe> = frames.iter().map(|f| keyframe(session, f)).collect();
    let last = frames.last().unwrap();
    for (k, f) in frames.iter().take(aliases).enumerate() {
        let mut kf = keyframe(session, f);
        kf.keyframe_id = 100_000 + k as u64;
        kf.timestamp = last.timestamp + 1.0 + k as f64 * 0.1;
        let mut p = f.pose;
        p.tx += 3.0;
        p.ty -= 1.0;
        kf.world_from_camera = Some(p);
        kfs.push(kf);
    }
    let poses = kfs.iter().map(|k| k.world_from_camera.unwrap()).collect();
    (kfs, poses)
}

pub fn position_error(a: &pb::Pose, b: &pb::Pose) -> f64 {
    ((a.tx - b.tx).powi(2) + (a.ty - b.ty).powi(2) + (a.tz - b.tz).powi(2)).sqrt()
}
