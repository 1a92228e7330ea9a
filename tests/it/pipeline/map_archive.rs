//! A map exported from one server and imported into another (issue 38).

use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use tonic::transport::Channel;

use super::support::*;
use crate::common::*;

/// A session as a map lists it: id, name, keyframes, aligned, map_from_session.
type SessionRow = (String, String, u64, bool, Option<pb::Sim3>);
/// A loop without its id and time: query session and keyframe, match session and keyframe,
/// status, inliers, match_from_query.
type LoopRow = (String, u64, String, u64, String, u32, Option<pb::Sim3>);

/// What a map answers, for before/after comparisons (loop ids and times excepted: an import
/// renumbers loops).
#[derive(Debug, PartialEq)]
struct MapState {
    sessions: Vec<SessionRow>,
    loops: Vec<LoopRow>,
    trajectories: Vec<pb::Trajectory>,
    /// (keyframe id, score bits) of the hits, sorted: sessions b and c hold the same frames, so
    /// equal scores tie and the index may rank (or cut at top_k) either session's copy first.
    hits: Vec<(u64, u64)>,
}

async fn state(
    client: &mut LoopClosureClient<Channel>,
    map: &str,
    query: &pb::QueryPlaceRequest,
) -> MapState {
    let m = client
        .get_map(pb::GetMapRequest { map: map.into() })
        .await
        .expect("get map")
        .into_inner();
    let mut loops = Vec::new();
    let mut trajectories = Vec::new();
    for s in &m.sessions {
        for l in list_loops(client, &s.session_id).await {
            loops.push((
                l.session_id,
                l.query_keyframe_id,
                l.match_session_id,
                l.match_keyframe_id,
                l.status,
                l.inliers,
                l.match_from_query,
            ));
        }
        trajectories.push(
            client
                .get_trajectory(pb::GetTrajectoryRequest {
                    session_id: s.session_id.clone(),
                })
                .await
                .expect("trajectory")
                .into_inner(),
        );
    }
    let mut hits: Vec<(u64, u64)> = client
        .query_place(query.clone())
        .await
        .expect("query place")
        .into_inner()
        .hits
        .into_iter()
        .map(|h| (h.keyframe_id, h.score.to_bits()))
        .collect();
    hits.sort();
    MapState {
        sessions: m
            .sessions
            .into_iter()
            .map(|s| {
                (
                    s.session_id,
                    s.name,
                    s.keyframes,
                    s.aligned,
                    s.map_from_session,
                )
            })
            .collect(),
        loops,
        trajectories,
        hits,
    }
}

/// Exports `map` from the running server with `loopd map export`, imports it with `loopd map
/// import` into a fresh data directory, starts a second server there with the same pipeline and
/// compares everything the map answers; then deletes it there and queries again.
pub async fn export_import_keeps_the_map(
    server: &loopd::server::RunningServer,
    client: &mut LoopClosureClient<Channel>,
    cfg: &loopd::config::Config,
    map: &str,
    query: pb::QueryPlaceRequest,
    map_from_b: &nalgebra::Isometry3<f64>,
) {
    let want = state(client, map, &query).await;
    assert!(!want.loops.is_empty() && !want.hits.is_empty());
    let work = tempfile::tempdir().unwrap();
    let archive = work.path().join("desk.loopdmap");
    let loopd = env!("CARGO_BIN_EXE_loopd");
    let run = |args: Vec<std::ffi::OsString>| {
        let out = std::process::Command::new(loopd)
            .args(&args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "loopd {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let data = server
        .service
        .store()
        .path()
        .parent()
        .unwrap()
        .to_path_buf();
    let exported = run(vec![
        "map".into(),
        "export".into(),
        map.into(),
        "--out".into(),
        archive.clone().into(),
        "--data-dir".into(),
        data.into(),
    ]);
    // Each session lists its loops as query and as match: an inter-session loop twice.
    let distinct: std::collections::BTreeSet<_> = want
        .loops
        .iter()
        .map(|l| (l.0.clone(), l.1, l.2.clone(), l.3))
        .collect();
    assert_eq!(exported["loops"].as_u64().unwrap() as usize, distinct.len());
    let second = work.path().join("second");
    let imported = run(vec![
        "map".into(),
        "import".into(),
        archive.clone().into(),
        "--data-dir".into(),
        second.clone().into(),
    ]);
    assert_eq!(imported["map"], map);
    // Importing it twice is refused by name, and under another name by its session ids.
    let again = std::process::Command::new(loopd)
        .args(["map", "import"])
        .arg(&archive)
        .arg("--data-dir")
        .arg(&second)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("--as NAME"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );

    let mut cfg2 = cfg.clone();
    cfg2.server.data_dir = second.clone();
    let server2 = loopd::server::start(&cfg2).await.expect("second server");
    let mut client2 = grpc(server2.grpc_addr).await;
    let t = std::time::Instant::now();
    while let Some(why) = server2.service.not_ready() {
        assert!(
            t.elapsed().as_secs() < 300,
            "the second server is not ready: {why}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    for s in &want.sessions {
        wait_for(&mut client2, &s.0, 600, "the imported session", |st| {
            st.idle
        })
        .await;
    }
    let got = state(&mut client2, map, &query).await;
    assert_eq!(got.sessions, want.sessions, "sessions and their alignment");
    assert_eq!(got.loops, want.loops, "loops");
    assert_eq!(got.trajectories, want.trajectories, "trajectories");
    assert_eq!(got.hits, want.hits, "place-query answers");
    // No optimisation was redone for the imported map: its revisions are the exported ones.
    assert!(!server2.service.store().map_needs_optimisation(map).unwrap());

    // Split and merged again there: b moved out to a map of its own loses its loops with a and
    // its alignment; merged back, it is queried again and aligned as in the single map.
    let b = want.sessions[1].0.clone();
    let moved = client2
        .move_session(pb::MoveSessionRequest {
            session_id: b.clone(),
            map: format!("{map}-b"),
        })
        .await
        .expect("move")
        .into_inner();
    assert!(moved.loops_removed > 0);
    wait_for(&mut client2, &b, 900, "the moved session's queries", |s| {
        s.idle && s.queried + 1 >= s.keyframes
    })
    .await;
    for l in list_loops(&mut client2, &b).await {
        assert_eq!(
            (l.session_id.as_str(), l.match_session_id.as_str()),
            (b.as_str(), b.as_str()),
            "alone in its map, b has loops only with itself: {l:?}"
        );
    }
    let alone = client2
        .get_map(pb::GetMapRequest { map: map.into() })
        .await
        .unwrap()
        .into_inner();
    assert!(
        alone.sessions.iter().all(|s| s.session_id != b),
        "{alone:?}"
    );
    assert_eq!(alone.sessions.len(), want.sessions.len() - 1);
    let merged = client2
        .merge_maps(pb::MergeMapsRequest {
            map: map.into(),
            from: format!("{map}-b"),
        })
        .await
        .expect("merge")
        .into_inner();
    assert_eq!(merged.sessions as usize, want.sessions.len());
    wait_for(&mut client2, &b, 900, "the merged session's queries", |s| {
        s.idle && s.queried + 1 >= s.keyframes
    })
    .await;
    let m = client2
        .get_map(pb::GetMapRequest { map: map.into() })
        .await
        .unwrap()
        .into_inner();
    assert!(m.inter_session_loops >= 1, "{m:?}");
    let sb = m.sessions.iter().find(|s| s.session_id == b).unwrap();
    assert!(sb.aligned, "{sb:?}");
    // b's keyframes in the map frame (a's world, the ground truth's), merged and single-map.
    let tb = client2
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: b.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let frames = tum_frames(170);
    let merged = map_frame_rms(sb.map_from_session.as_ref().unwrap(), &tb, &frames);
    let single = map_frame_rms(
        want.sessions[1].4.as_ref().unwrap(),
        &want.trajectories[1],
        &frames,
    );
    let (dt, dr) = iso_error(
        &iso(sb.map_from_session.as_ref().unwrap().pose.as_ref().unwrap()),
        map_from_b,
    );
    eprintln!(
        "b in the map frame vs the ground truth: merged {merged:.4} m RMS, single map {single:.4} m \
         RMS ({} keyframes); merged map_from_b {dt:.4} m / {dr:.2} deg from G⁻¹",
        tb.poses.len()
    );
    assert!(
        merged < 0.05,
        "b merged is {merged:.3} m RMS from the ground truth in the map frame (single map: {single:.3})"
    );

    // Deleted there: the place index no longer answers for it.
    client2
        .delete_map(pb::DeleteMapRequest {
            map: map.into(),
            vacuum: false,
        })
        .await
        .expect("delete map");
    let e = client2.query_place(query).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound, "{e:?}");
    server2.shutdown().await;
}

/// RMS distance, metres, between a session's keyframe positions mapped into the map frame by
/// `map_from_session` (p_map = s·R·p + t) and the ground-truth positions of the same frames.
fn map_frame_rms(map_from_session: &pb::Sim3, t: &pb::Trajectory, frames: &[Frame]) -> f64 {
    let a = iso(map_from_session.pose.as_ref().unwrap());
    let s = map_from_session.scale;
    let sq: Vec<f64> = t
        .poses
        .iter()
        .map(|p| {
            let w = p.world_from_camera.as_ref().unwrap();
            let x = nalgebra::Vector3::new(w.tx, w.ty, w.tz);
            let m = a.rotation * (s * x) + a.translation.vector;
            let g = &frames[p.keyframe_id as usize].pose;
            (m - nalgebra::Vector3::new(g.tx, g.ty, g.tz)).norm_squared()
        })
        .collect();
    (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
}
