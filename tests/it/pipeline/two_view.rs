//! Sessions without odometry recognise shared places by the two-view check.

use std::path::Path;

use loopd_proto::v1 as pb;

use super::support::*;
use crate::common::*;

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
temporal_exclusion_secs = 0.0
consecutive_hits = 1
suppression_radius = 0.0
suppression_radius_secs = 0.0
[pipeline.threshold]
mode = "fixed"
fixed = 0.0
[pipeline.disk]
max_side = 480
[pipeline.verification]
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
                ..Default::default()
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
    let metrics = crate::http_client::Client::new()
        .get_text(format!("http://{}/metrics", server.http_addr))
        .await;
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
