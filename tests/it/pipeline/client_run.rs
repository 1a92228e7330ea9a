//! The bundled client's run against the server: the final revision of loops closed after its stream.

use std::path::{Path, PathBuf};

use loopd_proto::v1 as pb;

use super::support::*;
use crate::common::*;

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
/// server's final revision at every keyframe, not the odometry it streamed, although its
/// proximity loop closure moved keyframes after sending them.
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
        connect: Default::default(),
        dataset,
        calib: None,
        topics: Default::default(),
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
        // With the proximity loop closure on (the default), its global adjustments move
        // keyframes after they were sent; the client tells the server in pose batches, so the
        // final revision starts from the poses the client holds and each written pose must still
        // be the server's exactly (client/src/vo/correction.rs).
        no_proximity: false,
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
    // The adjustments did move sent keyframes, and the server heard of it.
    let metrics = crate::http_client::Client::new()
        .get_text(format!("http://{}/metrics", server.http_addr))
        .await;
    let updated: f64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("loopd_poses_updated_total "))
        .expect("loopd_poses_updated_total in /metrics")
        .trim()
        .parse()
        .unwrap();
    assert!(updated > 0.0, "no pose update reached the server");
    eprintln!("{st:?}; largest correction of a keyframe {moved:.4} m; {updated} poses updated");
    // The revision is not the streamed odometry, so writing the odometry would have failed above.
    assert!(
        moved > 1e-4,
        "the final revision moved no keyframe ({moved} m)"
    );
    server.shutdown().await;
}
