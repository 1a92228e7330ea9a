//! The loop-closure pipeline end to end on real TUM fr1_rpy keyframes: the threshold state over
//! gRPC and HTTP across a restart, perceptual aliasing that must not corrupt the trajectory, and
//! a server killed during an optimisation.
//!
//! The networks are the real DISK and LightGlue (weights from tools/fetch-models.sh) at full
//! resolution (triangulation needs it: at 320 px DISK's keypoints are too few and too coarse for
//! the 2 px gate). To keep CI on two cores within minutes the sessions are short, the temporal
//! exclusion is 10 keyframes, and the vocabulary is a small disk-vlad one trained here on Gardens
//! Point (another dataset).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use loopd_proto::v1 as pb;
use pb::loop_closure_client::LoopClosureClient;
use pb::stream_keyframes_request::Item;
use tokio_stream::StreamExt;
use tonic::transport::Channel;

use crate::common::*;

/// A 16-centre disk-vlad vocabulary trained once per test run on every 20th Gardens Point
/// day_right image.
fn test_vocabulary() -> &'static Path {
    static VOCAB: OnceLock<PathBuf> = OnceLock::new();
    VOCAB.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("loopd-test-vocab-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("disk-vlad-16.safetensors");
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_loopd"))
            .args([
                "vocab",
                "build",
                "--backend",
                "disk-vlad",
                "--clusters",
                "16",
            ])
            .args(["--every", "20", "--disk-max-side", "320", "--images"])
            .arg(shared_data().join("gardens_point_walking/day_right"))
            .arg("--out")
            .arg(&out)
            .env("LOOPD_LOG", "warn")
            .status()
            .expect("run loopd vocab build");
        assert!(status.success(), "loopd vocab build failed");
        out
    })
}

/// A 24-D PCA-whitening of the test vocabulary's 2048-D disk-vlad descriptors, fitted once per
/// test run by `loopd vocab whiten` on every 4th Gardens Point night_right image (a traversal the
/// tests that use it do not stream).
fn test_whitening() -> &'static Path {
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
fn pipeline_args(suppression: &str) -> Vec<String> {
    vec![
        "--config".into(),
        test_config_file(suppression).display().to_string(),
    ]
}

fn test_config_text(suppression: &str) -> String {
    format!(
        r#"
[pipeline]
backend = "disk-vlad"
vocabulary = "{}"
temporal_exclusion = 10
consecutive_hits = 1
suppression_radius = {suppression}
query_delay = 1
[pipeline.threshold]
mode = "adaptive"
bootstrap = 5
[pipeline.verification]
# Two keyframes on each side (DPV-SLAM's triplet is 1): runs the worker's chaining of odometry
# relatives to the farther neighbours.
neighbours = 2
"#,
        test_vocabulary().display()
    )
}

fn test_config_file(suppression: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!(
        "loopd-test-pipeline-{}-{suppression}.toml",
        std::process::id()
    ));
    std::fs::write(&p, test_config_text(suppression)).unwrap();
    p
}

fn in_process_config(dir: &Path, suppression: &str) -> loopd::config::Config {
    let mut c = config(dir);
    let file = test_config_file(suppression);
    let loaded = loopd::config::Config::load(Some(&file)).expect("test config parses");
    c.pipeline = loaded.pipeline;
    c
}

async fn stream(client: &mut LoopClosureClient<Channel>, kfs: Vec<pb::Keyframe>) {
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

async fn status(client: &mut LoopClosureClient<Channel>, s: &str) -> pb::PipelineStatus {
    client
        .get_pipeline_status(pb::GetPipelineStatusRequest {
            session_id: s.into(),
        })
        .await
        .expect("pipeline status")
        .into_inner()
}

/// Waits until `done` holds for the session's status (panics after `secs`).
async fn wait_for(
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

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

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
    assert_eq!(t.mode, "adaptive");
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
    let j: serde_json::Value = reqwest::get(&url).await.unwrap().json().await.unwrap();
    assert_eq!(j["mode"], "adaptive");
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
    let missing = reqwest::get(format!(
        "http://{}/v1/sessions/nope/threshold",
        server.http_addr
    ))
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

/// Keyframes 0..n of fr1_rpy at their true poses, then `aliases` keyframes that repeat the
/// images of the first ones at poses shifted by 3 m: the same-looking place, elsewhere.
fn aliased_keyframes(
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

fn position_error(a: &pb::Pose, b: &pb::Pose) -> f64 {
    ((a.tx - b.tx).powi(2) + (a.ty - b.ty).powi(2) + (a.tz - b.tz).powi(2)).sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn perceptual_aliasing_does_not_corrupt_the_trajectory() {
    aliasing_case(None).await;
}

/// The same with the session declaring `loopd-client run`'s loose odometry noise: odometry that
/// may bend by a step per keyframe must still not bend 3 m to an aliased loop.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn perceptual_aliasing_does_not_corrupt_a_loosely_weighted_trajectory() {
    let noise = loopd_client::commands::parse_odometry_noise(
        loopd_client::commands::run::DEFAULT_ODOMETRY_NOISE,
    )
    .unwrap()
    .0;
    assert!(noise.is_some());
    aliasing_case(noise).await;
}

async fn aliasing_case(odometry_noise: Option<pb::OdometryNoise>) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = in_process_config(dir.path(), "0.0");
    let server = loopd::server::start(&cfg).await.expect("start");
    let mut client = grpc(server.grpc_addr).await;
    let session = create_session_with_noise(&mut client, "aliasing", odometry_noise)
        .await
        .unwrap()
        .id;
    let (kfs, sent) = aliased_keyframes(&session, 30, 14);
    let n = kfs.len() as u64;
    stream(&mut client, kfs).await;
    wait_for(&mut client, &session, 1200, "the pipeline to finish", |s| {
        s.idle && s.queried + 1 >= n
    })
    .await;
    let loops = client
        .list_loops(pb::ListLoopsRequest {
            session_id: session.clone(),
        })
        .await
        .unwrap()
        .into_inner()
        .loops;
    let aliased: Vec<&pb::Loop> = loops
        .iter()
        .filter(|l| l.query_keyframe_id >= 100_000 && l.match_keyframe_id < 100_000)
        .collect();
    // Identical images pass verification: the false loops reach the pose graph...
    let in_graph =
        |l: &pb::Loop| ["accepted", "outlier", "downweighted"].contains(&l.status.as_str());
    assert!(
        aliased.iter().any(|l| in_graph(l)),
        "no aliased loop reached the pose graph, the test tests nothing: {loops:#?}"
    );
    // ...which must refuse them (a `place`, from the two-view check, never enters it).
    for l in &aliased {
        assert!(
            ["rejected", "outlier", "downweighted", "place"].contains(&l.status.as_str()),
            "aliased loop kept as accepted: {l:?}"
        );
    }
    let t = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(t.revision >= 1, "no optimisation ran");
    let worst = t
        .poses
        .iter()
        .zip(&sent)
        .map(|(p, s)| position_error(p.world_from_camera.as_ref().unwrap(), s))
        .fold(0.0, f64::max);
    assert!(
        worst < 0.05,
        "the trajectory moved {worst:.3} m from the (consistent) client poses"
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_killed_during_an_optimisation_keeps_its_last_committed_revision() {
    let dir = tempfile::tempdir().unwrap();
    let args = pipeline_args("0.0");
    let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    let fault = [("LOOPD_FAULT_OPTIMISE_DELAY_MS", "4000")];
    let mut server = spawn_server_with(dir.path(), 0, &args, &fault);
    let mut client = grpc(server.grpc).await;
    let session = create_session(&mut client, "kill-optimise").await.id;
    let (kfs, _) = aliased_keyframes(&session, 30, 14);
    let (first, second) = kfs.split_at(36);
    stream(&mut client, first.to_vec()).await;
    // The first optimisation commits (after the injected delay).
    wait_for(&mut client, &session, 1200, "a first revision", |s| {
        s.revision >= 1
    })
    .await;
    let seen: Vec<u64> = list_loops(&mut client, &session)
        .await
        .iter()
        .map(|l| l.id)
        .collect();
    // More aliased loops: verification accepts one, its optimisation starts and sleeps before
    // the commit (the loop's status stays "accepted" until the commit); kill the server then.
    stream(&mut client, second.to_vec()).await;
    let t = Instant::now();
    loop {
        let fresh = list_loops(&mut client, &session)
            .await
            .into_iter()
            .any(|l| !seen.contains(&l.id) && l.status == "accepted");
        if fresh {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(1200),
            "no new accepted loop"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // The last committed revision as the API serves it, right before the kill.
    let before = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let committed = before.revision;
    let _ = server.child.kill();
    let _ = server.child.wait();

    // After the restart: the committed revision is intact, the database is sound.
    let store = loopd::store::Store::open(dir.path()).expect("open store");
    store.integrity_check().expect("integrity");
    let latest = store.latest_revision(&session).unwrap();
    // Nothing half-written: the newest revision is the one served before the kill (or, if the
    // optimisation under way won the race and committed in the last instant, the next one).
    assert!(
        latest == committed || latest == committed + 1,
        "revision {latest} after the kill, {committed} served before"
    );
    let stored = store.revision_poses(&session, committed).unwrap();
    for p in &before.poses {
        if let Some(s) = stored.get(&p.keyframe_id) {
            let w = p.world_from_camera.unwrap();
            assert!(position_error(&w, &loopd::api::grpc::convert::pose_out(&s.pose)) < 1e-9);
            assert!((p.scale - s.scale).abs() < 1e-9);
        }
    }
    assert!(!stored.is_empty() && stored.len() <= before.poses.len());
    drop(store);
    // The restarted pipeline redoes the optimisation that was killed.
    let mut server = spawn_server_with(dir.path(), 0, &args, &[]);
    let mut client = grpc(server.grpc).await;
    wait_for(
        &mut client,
        &session,
        1200,
        "a revision after the restart",
        |s| s.revision > latest,
    )
    .await;
    let _ = server.child.kill();
    let _ = server.child.wait();
}

async fn list_loops(client: &mut LoopClosureClient<Channel>, s: &str) -> Vec<pb::Loop> {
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
fn tum_depth_png(timestamp: f64) -> Option<Vec<u8>> {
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

fn iso(p: &pb::Pose) -> nalgebra::Isometry3<f64> {
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(p.tx, p.ty, p.tz),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            p.qw, p.qx, p.qy, p.qz,
        )),
    )
}

/// Translation (same units) and rotation (degrees) between two rigid transforms.
fn iso_error(a: &nalgebra::Isometry3<f64>, b: &nalgebra::Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (d.translation.vector.norm(), d.rotation.angle().to_degrees())
}

/// Two sessions of one map, both with TUM's depth images: `a` streams frames 0–58 at their
/// ground-truth poses, `b` frames 110–140 (which revisit `a`'s first views, per the dataset's
/// `revisit_pairs.txt`) at ground truth moved by a known rigid transform `G` (b's world =
/// G · a's world). The inter-session loops must be true against the ground truth, they must align
/// `b` to `a` with `map_from_session ≈ G⁻¹`, and a place query with an unseen frame and its
/// depth must return a verified `keyframe_from_query` equal to the ground-truth relative pose.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_inter_session_loop_aligns_two_sessions_and_a_place_query_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = in_process_config(dir.path(), "0.0");
    // Every query attempts its best hit, so the test does not hang on the score scale of the
    // small test vocabulary; false attempts are refused by verification.
    cfg.pipeline.threshold.mode = loopd::pipeline::threshold::ThresholdMode::Fixed;
    cfg.pipeline.threshold.fixed = 0.0;
    // This map's place index stores half-precision values (the other pipeline tests keep the
    // default f32), so the server's f16 path carries the inter-session retrieval and the place
    // query below.
    cfg.pipeline.index_precision = loopd::config::IndexPrecision::F16;
    let server = loopd::server::start(&cfg).await.expect("start");
    let mut client = grpc(server.grpc_addr).await;
    let a = create_session_in_map(&mut client, "a", "desk").await.id;
    let b = create_session_in_map(&mut client, "b", "desk").await.id;
    let frames = tum_frames(170);
    let g = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(2.0, -1.0, 0.5),
        nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.2, 0.6),
    );
    let with_depth = |session: &str, f: &Frame, world: &nalgebra::Isometry3<f64>| {
        let mut kf = keyframe(session, f);
        let p = world * iso(&f.pose);
        let (t, q) = (p.translation.vector, p.rotation.quaternion());
        kf.world_from_camera = Some(loopd::api::grpc::convert::pose_out(&loopd::domain::Pose {
            translation: [t.x, t.y, t.z],
            rotation_xyzw: [q.i, q.j, q.k, q.w],
        }));
        kf.depth = Some(pb::keyframe::Depth::DepthImage(pb::DepthImage {
            png: tum_depth_png(f.timestamp).expect("depth for the first 170 frames"),
            scale: 5000.0,
        }));
        kf
    };
    let id = nalgebra::Isometry3::identity();
    let ka: Vec<pb::Keyframe> = (0..=58)
        .step_by(2)
        .map(|i| with_depth(&a, &frames[i], &id))
        .collect();
    let kb: Vec<pb::Keyframe> = (110..=140)
        .step_by(2)
        .map(|i| with_depth(&b, &frames[i], &g))
        .collect();
    let (na, nb) = (ka.len() as u64, kb.len() as u64);
    stream(&mut client, ka).await;
    stream(&mut client, kb).await;
    wait_for(&mut client, &a, 1800, "session a's queries", |s| {
        s.idle && s.queried + 1 >= na
    })
    .await;
    wait_for(&mut client, &b, 1800, "session b's queries", |s| {
        s.idle && s.queried + 1 >= nb
    })
    .await;

    // Every accepted inter-session loop is true: its Sim(3) against the ground truth.
    let gt_pose = |kf: u64| iso(&frames[kf as usize].pose);
    let inter: Vec<pb::Loop> = list_loops(&mut client, &b)
        .await
        .into_iter()
        .filter(|l| l.match_session_id == a && l.status != "rejected")
        .collect();
    assert!(
        !inter.is_empty(),
        "no inter-session loop accepted: {:#?}",
        list_loops(&mut client, &b).await
    );
    for l in &inter {
        let m = l.match_from_query.as_ref().expect("a loop's Sim(3)");
        let got = iso(m.pose.as_ref().unwrap());
        let want = gt_pose(l.match_keyframe_id).inverse() * gt_pose(l.query_keyframe_id);
        let (dt, dr) = iso_error(&got, &want);
        assert!(
            l.depth_lifted,
            "both keyframes have depth images, so the loop's points are lifted with them: {l:?}"
        );
        eprintln!(
            "inter-session loop {} -> {}: {} inliers, {dt:.4} m, {dr:.2} deg, scale {:.4} from the ground truth",
            l.query_keyframe_id, l.match_keyframe_id, l.inliers, m.scale
        );
        assert!(
            dt < 0.10 && dr < 5.0 && (m.scale - 1.0).abs() < 0.1,
            "loop {} -> {} is {dt:.3} m / {dr:.2} deg / scale {:.3} from the ground truth",
            l.query_keyframe_id,
            l.match_keyframe_id,
            m.scale
        );
    }

    // The map aligns b to a: map_from_b = a_world_from_b_world = G⁻¹.
    let map = client
        .get_map(pb::GetMapRequest { map: "desk".into() })
        .await
        .expect("get map")
        .into_inner();
    assert!(map.inter_session_loops >= 1, "{map:?}");
    let sb = map
        .sessions
        .iter()
        .find(|s| s.session_id == b)
        .expect("b in the map");
    assert!(sb.aligned && sb.reference_session_id == a, "{sb:?}");
    let al = sb.map_from_session.as_ref().expect("alignment");
    let (dt, dr) = iso_error(&iso(al.pose.as_ref().unwrap()), &g.inverse());
    eprintln!(
        "map_from_b vs G⁻¹: {dt:.4} m, {dr:.2} deg, scale {:.4}",
        al.scale
    );
    assert!(
        dt < 0.05 && dr < 2.0 && (al.scale - 1.0).abs() < 0.05,
        "map_from_b is {dt:.3} m / {dr:.2} deg / scale {:.3} from G⁻¹",
        al.scale
    );

    // Relocalisation: frame 125 (not a keyframe) with sparse depth sampled from its depth image.
    let q = &frames[125];
    let depth = image::load_from_memory(&tum_depth_png(q.timestamp).unwrap())
        .unwrap()
        .to_luma16();
    let (mut du, mut dv, mut dd) = (Vec::new(), Vec::new(), Vec::new());
    for v in (0..depth.height()).step_by(4) {
        for u in (0..depth.width()).step_by(4) {
            let z = depth.get_pixel(u, v).0[0];
            if z > 0 {
                du.push(u as f32);
                dv.push(v as f32);
                dd.push(5000.0 / z as f32);
            }
        }
    }
    let hits = client
        .query_place(pb::QueryPlaceRequest {
            map: "desk".into(),
            image: q.jpeg.clone(),
            intrinsics: Some(tum_intrinsics()),
            top_k: 3,
            verify: true,
            depth_u: du,
            depth_v: dv,
            depth_inverse_depth: dd,
        })
        .await
        .expect("query place")
        .into_inner()
        .hits;
    let verified: Vec<&pb::PlaceHit> = hits.iter().filter(|h| h.verified).collect();
    assert!(!verified.is_empty(), "no hit verified: {hits:#?}");
    for h in verified {
        let got = iso(h
            .keyframe_from_query
            .as_ref()
            .unwrap()
            .pose
            .as_ref()
            .unwrap());
        let want = gt_pose(h.keyframe_id).inverse() * iso(&q.pose);
        let (dt, dr) = iso_error(&got, &want);
        eprintln!(
            "place query -> keyframe {}: {} inliers, {dt:.4} m, {dr:.2} deg",
            h.keyframe_id, h.inliers
        );
        assert!(
            dt < 0.10 && dr < 5.0,
            "query -> keyframe {} is {dt:.3} m / {dr:.2} deg from the ground truth",
            h.keyframe_id
        );
    }
    server.shutdown().await;
}

/// A Gardens Point keyframe: image `k` of `traversal`, identity pose (no odometry).
fn gardens_point_keyframe(session: &str, traversal: &str, k: u64) -> pb::Keyframe {
    let path = shared_data().join(format!("gardens_point_walking/{traversal}/Image{k:03}.jpg"));
    pb::Keyframe {
        session_id: session.to_string(),
        keyframe_id: k,
        timestamp: k as f64,
        image: std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
        world_from_camera: Some(loopd::api::grpc::convert::pose_out(&loopd::domain::Pose {
            translation: [0.0; 3],
            rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        })),
        depth: None,
        applied_revision: 0,
    }
}

/// Two sessions without odometry (identity poses) and without depth: nothing can be
/// triangulated, so no Sim(3) exists, but the two-view check (LightGlue + RANSAC fundamental
/// matrix) still recognises the shared places. Gardens Point day_left and day_right walk the same
/// path on either side of it, aligned frame by frame; every 20th frame is a keyframe, so a true
/// place has the same frame index (the dataset's tolerance is ±2 frames).
///
/// Retrieval runs on PCA-whitened descriptors (`[pipeline] whitening`, 2048 → 24 dimensions; the
/// other pipeline tests use raw ones), and the index stores them as int8 codes
/// (`index_precision = "int8"`; the others keep f32 or f16): the store must hold 24-D
/// descriptors under the whitened model's id, and the places must still be found. Restarted
/// without the whitening, the server describes the stored keyframes again under the raw model,
/// from their stored DISK features.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_without_odometry_recognise_shared_places_by_the_two_view_check() {
    let dir = tempfile::tempdir().unwrap();
    let write_config = |name: &str, whitening: &Path| {
        let file = dir.path().join(name);
        std::fs::write(
            &file,
            format!(
                r#"
[pipeline]
backend = "disk-vlad"
vocabulary = "{}"
whitening = "{}"
index_precision = "int8"
temporal_exclusion = 10
consecutive_hits = 1
suppression_radius = 0.0
[pipeline.threshold]
mode = "fixed"
fixed = 0.0
[pipeline.verification]
disk_max_side = 480
two_view_min_inliers = 40
"#,
                test_vocabulary().display(),
                whitening.display()
            ),
        )
        .unwrap();
        loopd::config::Config::load(Some(&file))
            .expect("test config parses")
            .pipeline
    };
    let mut cfg = config(&dir.path().join("data"));
    cfg.pipeline = write_config("two-view.toml", test_whitening());
    let server = loopd::server::start(&cfg).await.expect("start");
    let mut client = grpc(server.grpc_addr).await;
    let intrinsics = pb::CameraIntrinsics {
        fx: 835.0,
        fy: 835.0,
        cx: 479.5,
        cy: 269.5,
        distortion: Vec::new(),
        width: 960,
        height: 540,
    };
    let mut ids = Vec::new();
    for name in ["day_left", "day_right"] {
        let s = client
            .create_session(pb::CreateSessionRequest {
                name: name.into(),
                intrinsics: Some(intrinsics.clone()),
                map: "gardens".into(),
                odometry_noise: None,
            })
            .await
            .expect("create session")
            .into_inner();
        ids.push(s.id);
    }
    let frames: Vec<u64> = (0..200).step_by(20).collect();
    let n = frames.len() as u64;
    for (sid, traversal) in ids.iter().zip(["day_left", "day_right"]) {
        let kfs = frames
            .iter()
            .map(|&k| gardens_point_keyframe(sid, traversal, k))
            .collect();
        stream(&mut client, kfs).await;
    }
    for sid in &ids {
        wait_for(&mut client, sid, 1800, "the queries", |s| {
            s.idle && s.queried + 1 >= n
        })
        .await;
    }
    // Both directions: day_left's later keyframes may be queried after day_right's are stored.
    let loops = list_loops(&mut client, &ids[1]).await;
    let name = |s: &str| if s == ids[0] { "day_left" } else { "day_right" };
    for l in &loops {
        eprintln!(
            "{} {} -> {} {}: {} ({} inliers, similarity {:.3}) {}",
            name(&l.session_id),
            l.query_keyframe_id,
            name(&l.match_session_id),
            l.match_keyframe_id,
            l.status,
            l.inliers,
            l.similarity,
            l.reason
        );
    }
    // Without 3-D points no loop is metric, and none may enter the pose graph.
    assert!(
        loops
            .iter()
            .all(|l| l.status == "place" || l.status == "rejected"),
        "{loops:#?}"
    );
    let places: Vec<&pb::Loop> = loops.iter().filter(|l| l.status == "place").collect();
    // Every verified place is the same place (precision 1), and many shared places are found.
    for l in &places {
        assert_ne!(l.match_session_id, l.session_id);
        assert!(l.match_from_query.is_none(), "{l:?}");
        assert!(
            l.query_keyframe_id.abs_diff(l.match_keyframe_id) <= 2,
            "false place: {} {} -> {} ({} inliers)",
            name(&l.session_id),
            l.query_keyframe_id,
            l.match_keyframe_id,
            l.inliers
        );
    }
    assert!(
        places.len() * 3 >= loops.len().max(1) && places.len() >= 4,
        "only {} of {} candidates recognised as places",
        places.len(),
        loops.len()
    );
    let map = client
        .get_map(pb::GetMapRequest {
            map: "gardens".into(),
        })
        .await
        .expect("get map")
        .into_inner();
    assert_eq!(map.inter_session_places, places.len() as u64, "{map:?}");
    assert_eq!(map.inter_session_loops, 0, "{map:?}");
    // No metric transform: the sessions stay unaligned.
    assert!(map.sessions.iter().all(|s| !s.aligned), "{map:?}");
    // The status names the whitened model and its dimension.
    let st = status(&mut client, &ids[0]).await;
    assert!(st.descriptor_model.contains(":pca"), "{st:?}");
    assert_eq!((st.descriptor_dim, st.described), (24, n), "{st:?}");
    server.shutdown().await;
    // Every keyframe's stored descriptor is the whitened one: 24 values under a model id that
    // names the whitening.
    let db = rusqlite::Connection::open(dir.path().join("data").join("loopd.sqlite3")).unwrap();
    let rows: Vec<(String, i64, i64, i64)> = db
        .prepare("SELECT model_id, dim, length(data), COUNT(*) FROM descriptors GROUP BY model_id, dim, length(data)")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(rows.len(), 1, "{rows:?}");
    let (model, dim, bytes, count) = &rows[0];
    assert!(
        model.starts_with("disk-vlad:") && model.contains(":pca"),
        "{model}"
    );
    assert_eq!(
        (*dim, *bytes, *count),
        (24, 24 * 4, 2 * n as i64),
        "{rows:?}"
    );
    drop(db);

    // Without the whitening the restarted server describes every keyframe again under the raw
    // model (2048-D), from the DISK features it stored: DISK does not run again.
    cfg.pipeline = write_config("two-view-raw.toml", Path::new(""));
    let server = loopd::server::start(&cfg).await.expect("restart");
    let mut client = grpc(server.grpc_addr).await;
    for sid in &ids {
        wait_for(&mut client, sid, 600, "the raw descriptors", |s| {
            s.idle && s.described == n
        })
        .await;
    }
    let st = status(&mut client, &ids[1]).await;
    assert!(!st.descriptor_model.contains(":pca"), "{st:?}");
    assert_eq!(st.descriptor_dim, 2048, "{st:?}");
    let metrics = reqwest::get(format!("http://{}/metrics", server.http_addr))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let count = |stage: &str| {
        let key = format!("loopd_pipeline_stage_duration_seconds_count{{stage=\"{stage}\"}} ");
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(&key))
            .map_or(0.0, |v| v.trim().parse::<f64>().unwrap())
    };
    assert_eq!(count("describe"), 2.0 * n as f64, "{metrics}");
    assert_eq!(count("disk"), 0.0, "{metrics}");
    server.shutdown().await;
}

/// A TUM-layout folder whose `rgb.txt` plays fr1_rpy frames `0..n` forward and then backward
/// (absolute paths into the shared data, timestamps continued at 30 Hz): the way back revisits
/// every place of the way out.
fn there_and_back_dataset(dir: &Path, n: usize) -> PathBuf {
    let root = shared_data().join("tum_fr1_rpy");
    let text = std::fs::read_to_string(root.join("rgb.txt")).expect("rgb.txt");
    let frames: Vec<(f64, PathBuf)> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .take(n)
        .map(|l| {
            let mut v = l.split_whitespace();
            let t: f64 = v.next().unwrap().parse().unwrap();
            (t, root.join(v.next().unwrap()))
        })
        .collect();
    let ds = dir.join("there-and-back");
    std::fs::create_dir_all(&ds).unwrap();
    std::fs::copy(root.join("camera.txt"), ds.join("camera.txt")).unwrap();
    let mut out = String::from("# timestamp filename\n");
    let last = frames.last().unwrap().0;
    for (t, p) in &frames {
        out.push_str(&format!("{t:.6} {}\n", p.display()));
    }
    for (k, (_, p)) in frames.iter().rev().enumerate() {
        let t = last + (k + 1) as f64 / 30.0;
        out.push_str(&format!("{t:.6} {}\n", p.display()));
    }
    std::fs::write(ds.join("rgb.txt"), out).unwrap();
    ds
}

/// `timestamp → (t, q)` of a TUM trajectory file (`t tx ty tz qx qy qz qw`), timestamps in µs.
fn read_tum(path: &Path) -> std::collections::HashMap<i64, [f64; 7]> {
    std::fs::read_to_string(path)
        .expect("trajectory file")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|s| s.parse().unwrap()).collect();
            let mut p = [0.0; 7];
            p.copy_from_slice(&v[1..8]);
            ((v[0] * 1e6).round() as i64, p)
        })
        .collect()
}

/// `loopd-client run` against a server: the client's odometry streams a there-and-back
/// sequence, the server closes loops after the stream has ended (DISK takes seconds per
/// keyframe, the odometry milliseconds per frame), and the trajectory the client writes holds the
/// server's final revision at every keyframe, not the odometry it streamed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_client_run_writes_the_final_revision_of_loops_closed_after_its_stream() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = in_process_config(dir.path(), "5.0");
    let server = loopd::server::start(&cfg).await.expect("start");
    let dataset = there_and_back_dataset(dir.path(), 120);
    let out = dir.path().join("client.tum");
    // The command line's defaults, as `loopd-client run --quiet` gets them.
    let args = loopd_client::commands::run::RunArgs {
        server: format!("http://{}", server.grpc_addr),
        dataset,
        calib: None,
        seed: 0,
        name: Some("there-and-back".into()),
        map: None,
        max_in_flight: 16,
        reconnect_secs: 60,
        out: Some(out.clone()),
        settle_secs: 1200,
        odometry_noise: loopd_client::commands::parse_odometry_noise(
            loopd_client::commands::run::DEFAULT_ODOMETRY_NOISE,
        )
        .unwrap(),
        quiet: true,
    };
    tokio::task::spawn_blocking(move || loopd_client::commands::run::run(args))
        .await
        .unwrap()
        .expect("loopd-client run");

    let mut client = grpc(server.grpc_addr).await;
    let sessions = list_sessions(&mut client).await;
    let session = sessions
        .iter()
        .find(|s| s.name == "there-and-back")
        .expect("the client's session")
        .id
        .clone();
    let st = status(&mut client, &session).await;
    assert!(st.idle, "run returned before the pipeline was idle: {st:?}");
    assert!(st.loops_accepted >= 1 && st.revision >= 1, "{st:?}");
    // Monocular keyframes without depth: every measured loop was triangulated.
    let loops = list_loops(&mut client, &session).await;
    assert!(loops.iter().all(|l| !l.depth_lifted), "{loops:#?}");
    let traj = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let kfs = client
        .list_keyframes(pb::ListKeyframesRequest {
            session_id: session.clone(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .keyframes;
    let written = read_tum(&out);
    assert_eq!(written.len(), 240, "one pose per frame");
    let (mut moved, mut checked) = (0.0f64, 0);
    for p in &traj.poses {
        let kf = kfs
            .iter()
            .find(|k| k.keyframe_id == p.keyframe_id)
            .expect("keyframe of the revision");
        let w = p.world_from_camera.unwrap();
        let c = written
            .get(&((kf.timestamp * 1e6).round() as i64))
            .expect("the keyframe's frame in the client's trajectory");
        let err = ((c[0] - w.tx).powi(2) + (c[1] - w.ty).powi(2) + (c[2] - w.tz).powi(2)).sqrt();
        let dot = (c[3] * w.qx + c[4] * w.qy + c[5] * w.qz + c[6] * w.qw).abs();
        assert!(
            err < 1e-6 && dot > 1.0 - 1e-9,
            "keyframe {}: client {c:?}, revision {} {w:?}",
            p.keyframe_id,
            traj.revision
        );
        let o = kf.world_from_camera.unwrap();
        moved = moved
            .max(((o.tx - w.tx).powi(2) + (o.ty - w.ty).powi(2) + (o.tz - w.tz).powi(2)).sqrt());
        checked += 1;
    }
    assert_eq!(checked, kfs.len());
    eprintln!("{st:?}; largest correction of a keyframe {moved:.4} m");
    // The revision is not the streamed odometry, so writing the odometry would have failed above.
    assert!(
        moved > 1e-4,
        "the final revision moved no keyframe ({moved} m)"
    );
    server.shutdown().await;
}
