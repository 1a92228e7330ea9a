//! Shared helpers: locating the shared data, starting servers, building keyframes.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use loopd::config::Config;
use loopd::server::RunningServer;
use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use tonic::transport::Channel;

/// The shared data folder: `$LOOPD_SHARED/data`, or `shared/data` beside the repository (walking up).
pub fn shared_data() -> PathBuf {
    if let Ok(s) = std::env::var("LOOPD_SHARED") {
        return PathBuf::from(s).join("data");
    }
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let candidate = dir.join("shared/data");
        if candidate.is_dir() {
            return candidate;
        }
        if !dir.pop() {
            panic!(
                "shared data not found: set LOOPD_SHARED to the folder that holds data/tum_fr1_rpy"
            );
        }
    }
}

/// One TUM fr1_rpy frame: its timestamp, JPEG bytes and ground-truth pose (world_from_camera).
#[derive(Clone)]
pub struct Frame {
    pub index: u64,
    pub timestamp: f64,
    pub jpeg: Vec<u8>,
    pub pose: pb::Pose,
}

/// The first `n` frames of TUM fr1_rpy with their nearest ground-truth poses.
pub fn tum_frames(n: usize) -> Vec<Frame> {
    let root = shared_data().join("tum_fr1_rpy");
    let text = std::fs::read_to_string(root.join("frame_poses_nearest_gt.txt"))
        .expect("frame_poses_nearest_gt.txt");
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .take(n)
        .map(|l| {
            let v: Vec<&str> = l.split_whitespace().collect();
            let f = |i: usize| v[i].parse::<f64>().expect("number");
            let jpeg =
                std::fs::read(root.join("rgb").join(format!("{}.jpg", v[1]))).expect("frame jpeg");
            Frame {
                index: v[0].parse().expect("index"),
                timestamp: f(1),
                jpeg,
                pose: pb::Pose {
                    tx: f(4),
                    ty: f(5),
                    tz: f(6),
                    qx: f(7),
                    qy: f(8),
                    qz: f(9),
                    qw: f(10),
                },
            }
        })
        .collect()
}

/// Every `step`-th frame of TUM fr1_rpy (at most `n`), with its nearest ground-truth pose.
pub fn tum_frames_every(step: usize, n: usize) -> Vec<Frame> {
    let all = tum_frames(usize::MAX);
    all.into_iter().step_by(step.max(1)).take(n).collect()
}

/// TUM fr1 intrinsics (640×480, with distortion).
pub fn tum_intrinsics() -> pb::CameraIntrinsics {
    pb::CameraIntrinsics {
        fx: 517.306408,
        fy: 516.469215,
        cx: 318.643040,
        cy: 255.313989,
        distortion: vec![0.262383, -0.953104, -0.005358, 0.002628, 1.163314],
        width: 640,
        height: 480,
    }
}

/// A keyframe message of `session` from a frame.
pub fn keyframe(session: &str, f: &Frame) -> pb::Keyframe {
    pb::Keyframe {
        session_id: session.to_string(),
        keyframe_id: f.index,
        timestamp: f.timestamp,
        image: f.jpeg.clone(),
        world_from_camera: Some(f.pose),
        depth: None,
        applied_revision: 0,
    }
}

/// A config on port 0 (both APIs) with its data in `dir`.
pub fn config(dir: &Path) -> Config {
    let mut c = Config::defaults().expect("defaults");
    c.server.grpc_addr = "127.0.0.1:0".parse().unwrap();
    c.server.http_addr = "127.0.0.1:0".parse().unwrap();
    c.server.data_dir = dir.to_path_buf();
    c.server.shutdown_timeout_secs = 5;
    // Storage tests do not run loop detection (the pipeline tests configure it themselves).
    c.pipeline.backend = loopd::config::Backend::None;
    c
}

/// Starts a server in this process.
pub async fn start(dir: &Path) -> RunningServer {
    loopd::server::start(&config(dir))
        .await
        .expect("server starts")
}

/// A gRPC client of a server.
pub async fn grpc(addr: std::net::SocketAddr) -> LoopClosureClient<Channel> {
    LoopClosureClient::connect(format!("http://{addr}"))
        .await
        .expect("connect")
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20)
}

/// A plaintext gRPC client, or `None` when the connection itself fails.
pub async fn grpc_try(addr: std::net::SocketAddr) -> Option<LoopClosureClient<Channel>> {
    LoopClosureClient::connect(format!("http://{addr}"))
        .await
        .ok()
}

/// Every session of the server.
pub async fn list_sessions(client: &mut LoopClosureClient<Channel>) -> Vec<pb::Session> {
    client
        .list_sessions(pb::ListSessionsRequest::default())
        .await
        .expect("list sessions")
        .into_inner()
        .sessions
}

/// Creates a TUM-sized session.
pub async fn create_session(client: &mut LoopClosureClient<Channel>, name: &str) -> pb::Session {
    create_session_in_map(client, name, "").await
}

/// `GET url` as JSON.
pub async fn get_json(http: &crate::http_client::Client, url: &str) -> serde_json::Value {
    http.get_json(url).await
}

/// Creates a session with TUM fr1 intrinsics that declares `odometry_noise`.
pub async fn create_session_with_noise(
    client: &mut LoopClosureClient<Channel>,
    name: &str,
    odometry_noise: Option<pb::OdometryNoise>,
) -> Result<pb::Session, tonic::Status> {
    client
        .create_session(pb::CreateSessionRequest {
            name: name.into(),
            intrinsics: Some(tum_intrinsics()),
            map: String::new(),
            odometry_noise,
            ..Default::default()
        })
        .await
        .map(|r| r.into_inner())
}

/// Creates a session with TUM fr1 intrinsics in map `map` (empty: a map of its own).
pub async fn create_session_in_map(
    client: &mut LoopClosureClient<Channel>,
    name: &str,
    map: &str,
) -> pb::Session {
    client
        .create_session(pb::CreateSessionRequest {
            name: name.into(),
            intrinsics: Some(tum_intrinsics()),
            map: map.into(),
            odometry_noise: None,
            ..Default::default()
        })
        .await
        .expect("create session")
        .into_inner()
}

/// Everything stored about a session, for before/after comparisons: keyframe infos (without the
/// storage time), image bytes and the trajectory.
#[derive(Debug, PartialEq)]
pub struct Snapshot {
    pub keyframes: Vec<(u64, f64, Option<pb::Pose>, String, u64, String)>,
    pub images: Vec<Vec<u8>>,
    pub trajectory: pb::Trajectory,
}

/// Reads a session's snapshot over gRPC.
pub async fn snapshot(client: &mut LoopClosureClient<Channel>, session: &str) -> Snapshot {
    let infos = client
        .list_keyframes(pb::ListKeyframesRequest {
            session_id: session.into(),
            after_keyframe_id: None,
            limit: 0,
        })
        .await
        .expect("list keyframes")
        .into_inner()
        .keyframes;
    let mut images = Vec::new();
    for k in &infos {
        let img = client
            .get_keyframe_image(pb::GetKeyframeImageRequest {
                session_id: session.into(),
                keyframe_id: k.keyframe_id,
            })
            .await
            .expect("image")
            .into_inner();
        images.push(img.data);
    }
    let trajectory = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session.into(),
        })
        .await
        .expect("trajectory")
        .into_inner();
    Snapshot {
        keyframes: infos
            .into_iter()
            .map(|k| {
                (
                    k.keyframe_id,
                    k.timestamp,
                    k.world_from_camera,
                    k.image_format,
                    k.image_bytes,
                    k.depth_kind,
                )
            })
            .collect(),
        images,
        trajectory,
    }
}

/// A `loopd serve` child process.
pub struct ServerProcess {
    pub child: Child,
    pub grpc: std::net::SocketAddr,
}

/// Starts the `loopd` binary on `dir` (gRPC on `grpc_port`, 0 for any) and waits for its
/// "listening" line.
pub fn spawn_server(dir: &Path, grpc_port: u16) -> ServerProcess {
    spawn_server_with(dir, grpc_port, &["--backend", "none"], &[])
}

/// [`spawn_server`] with extra arguments and environment variables.
pub fn spawn_server_with(
    dir: &Path,
    grpc_port: u16,
    args: &[&str],
    env: &[(&str, &str)],
) -> ServerProcess {
    use std::io::BufRead;
    let mut child = Command::new(env!("CARGO_BIN_EXE_loopd"))
        .args([
            "serve",
            "--grpc-addr",
            &format!("127.0.0.1:{grpc_port}"),
            "--http-addr",
            "127.0.0.1:0",
        ])
        .args(args)
        .arg("--data-dir")
        .arg(dir)
        .env("LOOPD_LOG", "warn")
        .envs(env.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn loopd");
    let stdout = child.stdout.take().expect("stdout");
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .expect("read listening line");
    let v: serde_json::Value =
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("bad listening line {line:?}: {e}"));
    ServerProcess {
        child,
        grpc: v["grpc"].as_str().expect("grpc").parse().expect("addr"),
    }
}

/// A free TCP port on loopback (bound and released; good enough for tests).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}
