//! An inter-session loop aligns two sessions; a place query verifies.

use loopd_proto::v1 as pb;

use super::support::*;
use crate::common::*;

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
    cfg.pipeline.threshold.mode = loopd::loops::ThresholdMode::Fixed;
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
    for h in verified.iter().copied() {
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
        // Relocalisation in the map frame (a's world, the ground truth's): map_from_camera is
        // the query's ground-truth pose, whichever session's keyframe verified it.
        let m = h
            .map_from_camera
            .as_ref()
            .expect("a verified hit's map_from_camera");
        assert_eq!(
            h.map_frame_session_id, a,
            "the map frame is the reference session's"
        );
        let (dt, dr) = iso_error(&iso(m.pose.as_ref().unwrap()), &iso(&q.pose));
        eprintln!(
            "relocalised via {} keyframe {}: {dt:.4} m, {dr:.2} deg, scale {:.4} from the ground truth",
            if h.session_id == a { "a" } else { "b" },
            h.keyframe_id,
            m.scale
        );
        assert!(
            dt < 0.10 && dr < 5.0 && (m.scale - 1.0).abs() < 0.1,
            "map_from_camera via keyframe {} is {dt:.3} m / {dr:.2} deg / scale {:.3} from the ground truth",
            h.keyframe_id,
            m.scale
        );
    }

    // A robot restarting at frame 125 joins the map anchored at that pose: session c's world is
    // the camera frame of frame 125 (its odometry starts at the identity there), its alignment
    // the relocalised map_from_camera. Its later keyframes land where the ground truth puts them
    // in the map frame, and its inter-session loops are true.
    let anchor = verified[0];
    let c = client
        .create_session(pb::CreateSessionRequest {
            name: "c".into(),
            intrinsics: Some(tum_intrinsics()),
            map: "desk".into(),
            map_from_session: anchor.map_from_camera,
            reference_session_id: anchor.map_frame_session_id.clone(),
            ..Default::default()
        })
        .await
        .expect("an anchored session")
        .into_inner()
        .id;
    let world_c = iso(&q.pose).inverse();
    let kc: Vec<pb::Keyframe> = (126..=150)
        .step_by(2)
        .map(|i| with_depth(&c, &frames[i], &world_c))
        .collect();
    let nc = kc.len() as u64;
    stream(&mut client, kc).await;
    wait_for(&mut client, &c, 1800, "session c's queries", |s| {
        s.idle && s.queried + 1 >= nc
    })
    .await;
    let map = client
        .get_map(pb::GetMapRequest { map: "desk".into() })
        .await
        .unwrap()
        .into_inner();
    let sc = map.sessions.iter().find(|s| s.session_id == c).unwrap();
    assert!(sc.aligned && sc.reference_session_id == a, "{sc:?}");
    let al = sc.map_from_session.as_ref().unwrap();
    let (at, ar) = iso_error(&iso(al.pose.as_ref().unwrap()), &world_c.inverse());
    let tc = client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: c.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let a_c = iso(al.pose.as_ref().unwrap());
    let sq: Vec<f64> = tc
        .poses
        .iter()
        .map(|p| {
            let w = p.world_from_camera.as_ref().unwrap();
            let m = a_c.rotation * (al.scale * nalgebra::Vector3::new(w.tx, w.ty, w.tz))
                + a_c.translation.vector;
            let g = &frames[p.keyframe_id as usize].pose;
            (m - nalgebra::Vector3::new(g.tx, g.ty, g.tz)).norm_squared()
        })
        .collect();
    let rms = (sq.iter().sum::<f64>() / sq.len() as f64).sqrt();
    let c_inter: Vec<pb::Loop> = list_loops(&mut client, &c)
        .await
        .into_iter()
        .filter(|l| l.session_id == c && l.match_session_id != c && l.status != "rejected")
        .collect();
    eprintln!(
        "anchored session c: alignment {at:.4} m / {ar:.2} deg from the ground truth, keyframes \
         {rms:.4} m RMS from the ground truth in the map frame, {} inter-session loops",
        c_inter.len()
    );
    assert!(
        !c_inter.is_empty(),
        "the anchored session closes no loop with the map"
    );
    assert!(
        rms < 0.05,
        "the anchored session is {rms:.3} m RMS from the ground truth"
    );
    for l in &c_inter {
        let m = l.match_from_query.as_ref().unwrap();
        let (dt, dr) = iso_error(
            &iso(m.pose.as_ref().unwrap()),
            &(gt_pose(l.match_keyframe_id).inverse() * gt_pose(l.query_keyframe_id)),
        );
        assert!(
            dt < 0.10 && dr < 5.0,
            "c's loop {l:?} is {dt:.3} m / {dr:.2} deg off"
        );
    }

    // The map survives export and import into another server: same loops, trajectories,
    // alignment and place-query answers; deleting it there leaves no index entry.
    let query = pb::QueryPlaceRequest {
        map: "desk".into(),
        image: q.jpeg.clone(),
        intrinsics: Some(tum_intrinsics()),
        top_k: 3,
        verify: false,
        ..Default::default()
    };
    super::map_archive::export_import_keeps_the_map(
        &server,
        &mut client,
        &cfg,
        "desk",
        query,
        &g.inverse(),
    )
    .await;
    server.shutdown().await;
}
