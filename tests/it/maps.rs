//! Maps as objects (issue 38): create, list, get, rename, relabel, move a session, delete — over
//! gRPC and HTTP — and a backup taken while keyframes stream in.

use std::collections::BTreeSet;

use loopd_proto::v1 as pb;
use serde_json::{Value, json};
use tonic::Code;

use crate::common::*;

/// Whether `needle` occurs in `hay`.
fn contains(hay: &[u8], needle: &[u8]) -> bool {
    hay.windows(needle.len()).any(|w| w == needle)
}

/// The bytes of the database file and its write-ahead log (what a disk holds of the store).
fn database_bytes(dir: &std::path::Path) -> Vec<u8> {
    let mut out = Vec::new();
    for name in ["loopd.sqlite3", "loopd.sqlite3-wal"] {
        if let Ok(b) = std::fs::read(dir.join(name)) {
            out.extend(b);
        }
    }
    out
}

fn with_token<T>(msg: T, token: &str) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    r.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    r
}

fn token(server: &loopd::server::RunningServer, role: loopd::auth::Role, maps: &[&str]) -> String {
    loopd::service::issue_token(
        server.service.store(),
        loopd::auth::NewToken {
            name: format!("{role}"),
            role,
            maps: maps.iter().map(|m| m.to_string()).collect(),
            expires_at: None,
        },
    )
    .expect("token")
    .token
}

/// The whole lifecycle, each step checked against what was sent: sizes are the bytes of the
/// JPEGs and depth points stored; a rename carries the sessions and a map-scoped token along;
/// moving a session re-homes it; deleting a map removes every row and overwrites its images in
/// the database file and log.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_map_is_created_listed_renamed_moved_and_deleted_over_both_apis() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let base = format!("http://{}", server.http_addr);
    let http = crate::http_client::Client::new();

    // Create over HTTP with labels; the same name again is a conflict.
    let body = json!({"name": "lab", "metadata": {"site": "ground floor", "owner": "team a"}});
    let r = http
        .post(format!("{base}/v1/maps"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let created: Value = r.json().await.unwrap();
    assert_eq!(created["name"], "lab");
    assert_eq!(created["metadata"]["site"], "ground floor");
    assert_eq!(created["sessions"], 0);
    let again = http
        .post(format!("{base}/v1/maps"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(again.status().as_u16(), 409);
    let bad = client
        .create_map(pb::CreateMapRequest {
            name: "x".into(),
            metadata: [(" ".to_string(), "v".to_string())].into(),
        })
        .await
        .unwrap_err();
    assert_eq!(bad.code(), Code::InvalidArgument, "{bad:?}");
    assert!(bad.message().contains("metadata"), "{}", bad.message());

    // Two sessions in it, one elsewhere; keyframes with images and sparse depth.
    let a = create_session_in_map(&mut client, "a", "lab").await.id;
    let b = create_session_in_map(&mut client, "b", "lab").await.id;
    let c = create_session_in_map(&mut client, "c", "yard").await.id;
    let frames = tum_frames(5);
    let mut lab_bytes = 0u64;
    for (sid, fs) in [
        (&a, &frames[0..2]),
        (&b, &frames[2..4]),
        (&c, &frames[4..5]),
    ] {
        for f in fs {
            let mut kf = keyframe(sid, f);
            kf.depth = Some(pb::keyframe::Depth::SparseDepth(pb::SparseDepth {
                points: vec![
                    pb::DepthPoint {
                        u: 10.0,
                        v: 20.0,
                        inverse_depth: 0.5
                    };
                    3
                ],
            }));
            if *sid != c {
                lab_bytes += f.jpeg.len() as u64 + 3 * 12;
            }
            client.add_keyframe(kf).await.expect("keyframe");
        }
    }

    // Listed over both APIs with the same counts; sizes are what was stored.
    let listed = client
        .list_maps(pb::ListMapsRequest {})
        .await
        .unwrap()
        .into_inner()
        .maps;
    let lab = listed.iter().find(|m| m.name == "lab").expect("lab listed");
    assert_eq!((lab.sessions, lab.keyframes, lab.loops), (2, 4, 0));
    assert_eq!(
        lab.stored_bytes, lab_bytes,
        "images + 12 bytes per depth point"
    );
    assert_eq!(
        lab.metadata.get("owner").map(String::as_str),
        Some("team a")
    );
    let names: BTreeSet<String> = listed.iter().map(|m| m.name.clone()).collect();
    assert_eq!(names, ["lab", "yard"].map(String::from).into());
    let over_http: Value = http.get_json(format!("{base}/v1/maps")).await;
    let lab_http = over_http["maps"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "lab")
        .unwrap();
    assert_eq!(lab_http["stored_bytes"], lab_bytes);
    assert_eq!(lab_http["keyframes"], 4);
    let got = client
        .get_map(pb::GetMapRequest { map: "lab".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got.summary.as_ref().unwrap().keyframes, 4);
    assert_eq!(got.sessions.len(), 2);

    // A robot limited to `lab` sees only it, may not rename or delete it.
    let robot = token(&server, loopd::auth::Role::Robot, &["lab"]);
    let seen = client
        .list_maps(with_token(pb::ListMapsRequest {}, &robot))
        .await
        .unwrap()
        .into_inner()
        .maps;
    assert_eq!(
        seen.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(),
        ["lab"]
    );
    let refused = client
        .delete_map(with_token(
            pb::DeleteMapRequest {
                map: "lab".into(),
                vacuum: false,
            },
            &robot,
        ))
        .await
        .unwrap_err();
    assert_eq!(refused.code(), Code::PermissionDenied, "{refused:?}");
    let hidden = client
        .delete_map(with_token(
            pb::DeleteMapRequest {
                map: "yard".into(),
                vacuum: false,
            },
            &robot,
        ))
        .await
        .unwrap_err();
    assert_eq!(
        hidden.code(),
        Code::NotFound,
        "another map does not exist for it"
    );

    // Rename over gRPC: sessions follow, the old name is gone, the robot's scope follows.
    let renamed = client
        .update_map(pb::UpdateMapRequest {
            map: "lab".into(),
            name: Some("lab-2026".into()),
            replace_metadata: true,
            metadata: [("site".to_string(), "first floor".to_string())].into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(renamed.name, "lab-2026");
    assert_eq!(renamed.keyframes, 4);
    assert_eq!(renamed.metadata.len(), 1);
    let sa = client
        .get_session(pb::GetSessionRequest {
            session_id: a.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(sa.map, "lab-2026");
    let old = client
        .get_map(pb::GetMapRequest { map: "lab".into() })
        .await
        .unwrap_err();
    assert_eq!(old.code(), Code::NotFound);
    let as_robot = client
        .get_map(with_token(
            pb::GetMapRequest {
                map: "lab-2026".into(),
            },
            &robot,
        ))
        .await
        .expect("the robot's token follows the rename")
        .into_inner();
    assert_eq!(as_robot.sessions.len(), 2);
    // Renaming onto an existing map is refused and changes nothing.
    let clash = http
        .patch(format!("{base}/v1/maps/lab-2026"))
        .json(&json!({"name": "yard"}))
        .send()
        .await
        .unwrap();
    assert_eq!(clash.status().as_u16(), 409);
    let empty = http
        .patch(format!("{base}/v1/maps/lab-2026"))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(empty.status().as_u16(), 400);
    let null = http
        .patch(format!("{base}/v1/maps/lab-2026"))
        .json(&json!({"metadata": null}))
        .send()
        .await
        .unwrap();
    assert_eq!(null.status().as_u16(), 400, "null is not a set of labels");

    // Move b to `yard` over HTTP.
    let r = http
        .post(format!("{base}/v1/sessions/{b}/move"))
        .json(&json!({"map": "yard"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let moved: Value = r.json().await.unwrap();
    assert_eq!(moved["from_map"], "lab-2026");
    assert_eq!(moved["to_map"], "yard");
    let yard = client
        .get_map(pb::GetMapRequest { map: "yard".into() })
        .await
        .unwrap()
        .into_inner();
    let ids: BTreeSet<String> = yard.sessions.iter().map(|s| s.session_id.clone()).collect();
    assert_eq!(ids, [b.clone(), c.clone()].into());
    assert_eq!(yard.summary.unwrap().keyframes, 3);

    // Delete lab-2026 (session a, frames 0 and 1): its images are in the file before, and
    // neither a row nor the image bytes after.
    let probe = |f: &Frame| f.jpeg[f.jpeg.len() / 2..f.jpeg.len() / 2 + 64].to_vec();
    server.service.store().checkpoint();
    let before = database_bytes(dir.path());
    assert!(
        contains(&before, &probe(&frames[0])),
        "the stored image is in the database file before the deletion"
    );
    let r = http
        .delete(format!("{base}/v1/maps/lab-2026"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let d: Value = r.json().await.unwrap();
    assert_eq!(
        (
            d["deleted_sessions"].clone(),
            d["deleted_keyframes"].clone()
        ),
        (json!(1), json!(2))
    );
    let after = database_bytes(dir.path());
    for f in &frames[0..2] {
        assert!(
            !contains(&after, &probe(f)),
            "frame {}'s image bytes are still in the database file after deleting its map",
            f.index
        );
    }
    assert!(
        contains(&after, &probe(&frames[2])),
        "a moved session's image stays"
    );
    let gone = client
        .get_session(pb::GetSessionRequest {
            session_id: a.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(gone.code(), Code::NotFound);
    let conn = rusqlite::Connection::open(dir.path().join("loopd.sqlite3")).unwrap();
    for table in [
        "keyframes",
        "client_poses",
        "sessions",
        "loops",
        "place_queries",
    ] {
        let col = if table == "sessions" {
            "id"
        } else {
            "session_id"
        };
        let n: i64 = conn
            .query_row(
                &format!("SELECT COUNT(*) FROM {table} WHERE {col} = ?1"),
                [&a],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(n, 0, "{table} keeps rows of the deleted map's session");
    }
    let n: i64 = conn
        .query_row(
            "SELECT COUNT(*) FROM maps WHERE name = 'lab-2026'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(n, 0);
    // Deleting it again: not found.
    let again = client
        .delete_map(pb::DeleteMapRequest {
            map: "lab-2026".into(),
            vacuum: true,
        })
        .await
        .unwrap_err();
    assert_eq!(again.code(), Code::NotFound);
    // VACUUM shrinks the file to what remains.
    let size = std::fs::metadata(dir.path().join("loopd.sqlite3"))
        .unwrap()
        .len();
    let d = client
        .delete_map(pb::DeleteMapRequest {
            map: "yard".into(),
            vacuum: true,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((d.deleted_sessions, d.deleted_keyframes), (2, 3));
    let shrunk = std::fs::metadata(dir.path().join("loopd.sqlite3"))
        .unwrap()
        .len();
    assert!(shrunk < size, "VACUUM: {size} -> {shrunk} bytes");
    assert!(list_sessions(&mut client).await.is_empty());
    server.shutdown().await;
}

/// `loopd backup` while keyframes stream in: the copy is a consistent database holding every
/// keyframe acknowledged before the backup began, byte for byte, and only whole keyframes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_backup_during_streaming_holds_every_keyframe_acknowledged_before_it() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let mut client = grpc(server.grpc_addr).await;
    let sid = create_session(&mut client, "backup").await.id;
    let frames = tum_frames(80);
    let acked = std::sync::Arc::new(std::sync::Mutex::new(Vec::<u64>::new()));
    let writer = {
        let (acked, sid, frames) = (
            acked.clone(),
            sid.clone(),
            frames.iter().map(|f| keyframe(&sid, f)).collect::<Vec<_>>(),
        );
        let mut client = grpc(server.grpc_addr).await;
        tokio::spawn(async move {
            for kf in frames {
                let id = kf.keyframe_id;
                client.add_keyframe(kf).await.expect("keyframe");
                acked.lock().unwrap().push(id);
            }
            let _ = sid;
        })
    };
    while acked.lock().unwrap().len() < 20 {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    let before: Vec<u64> = acked.lock().unwrap().clone();
    let out = dir.path().join("backup.sqlite3");
    let data = dir.path().to_path_buf();
    let o = out.clone();
    let status = tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_loopd"))
            .args(["backup", "--out"])
            .arg(&o)
            .arg("--data-dir")
            .arg(&data)
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let report: Value = serde_json::from_slice(&status.stdout).unwrap();
    assert!(report["bytes"].as_u64().unwrap() > 0);
    writer.await.unwrap();
    let all = acked.lock().unwrap().len();
    eprintln!(
        "backup began after {} of {all} acknowledgements",
        before.len()
    );

    let restored = tempfile::tempdir().unwrap();
    std::fs::copy(&out, restored.path().join("loopd.sqlite3")).unwrap();
    let store = loopd::store::Store::open(restored.path()).unwrap();
    store.integrity_check().unwrap();
    let kfs = store.keyframes(&sid, None, 10_000).unwrap();
    let ids: Vec<u64> = kfs.iter().map(|k| k.keyframe_id).collect();
    assert!(ids.len() >= before.len() && ids.len() <= all);
    assert_eq!(
        ids,
        frames[..ids.len()]
            .iter()
            .map(|f| f.index)
            .collect::<Vec<_>>(),
        "a prefix of the stream"
    );
    for id in &before {
        assert!(
            ids.contains(id),
            "keyframe {id} was acknowledged before the backup began"
        );
    }
    for f in &frames[..ids.len()] {
        let (_, img) = store.keyframe_image(&sid, f.index).unwrap().unwrap();
        assert_eq!(img, f.jpeg, "keyframe {}'s image", f.index);
    }
    server.shutdown().await;
}
