//! Reading a session's trajectory back from the store: the newest revision's poses, and
//! keyframes stored after it chained by odometry ([`crate::loops::graph`]).

use std::collections::HashMap;

use crate::domain::{KeyframePose, Trajectory};
use crate::error::Result;
use crate::loops::convert;
use crate::loops::graph;
use crate::store::Store;

/// The latest trajectory of a session: the newest revision's poses, and keyframes stored after
/// it chained to their predecessor by odometry (see [`crate::loops::graph`]).
pub fn trajectory(store: &Store, session_id: &str) -> Result<Trajectory> {
    if store.latest_revision(session_id)? == 0 {
        // Never optimised: the client's poses (and scales, 1 unless updated) exactly as stored.
        return Ok(Trajectory {
            session_id: session_id.to_string(),
            revision: 0,
            poses: store
                .odometry(session_id)?
                .into_iter()
                .map(|r| KeyframePose {
                    keyframe_id: r.keyframe_id,
                    timestamp: r.timestamp,
                    world_from_camera: r.pose,
                    scale: r.scale,
                })
                .collect(),
        });
    }
    let (kfs, rel, revision, latest) = session_graph_inputs(store, session_id)?;
    let poses = graph::current_poses(&kfs, &rel, &latest);
    Ok(Trajectory {
        session_id: session_id.to_string(),
        revision,
        poses: kfs
            .iter()
            .zip(poses)
            .map(|(k, p)| KeyframePose {
                keyframe_id: k.keyframe_id,
                timestamp: k.timestamp,
                world_from_camera: convert::pose(&p.to_se3()),
                scale: p.scale,
            })
            .collect(),
    })
}

/// Odometry, relatives, latest revision number and its poses of a session.
#[allow(clippy::type_complexity)]
pub(crate) fn session_graph_inputs(
    store: &Store,
    session_id: &str,
) -> Result<(
    Vec<graph::KeyframeOdometry>,
    Vec<loopd_geometry::Sim3>,
    u64,
    HashMap<u64, loopd_geometry::Sim3>,
)> {
    let rows = store.odometry(session_id)?;
    let kfs: Vec<graph::KeyframeOdometry> = rows
        .iter()
        .map(|r| graph::KeyframeOdometry {
            keyframe_id: r.keyframe_id,
            timestamp: r.timestamp,
            client: convert::se3(&r.pose),
            applied_revision: r.applied_revision,
            scale: r.scale,
        })
        .collect();
    let mut revs: HashMap<u64, HashMap<u64, loopd_geometry::Sim3>> = HashMap::new();
    for r in rows.iter().map(|r| r.applied_revision).filter(|r| *r > 0) {
        if let std::collections::hash_map::Entry::Vacant(e) = revs.entry(r) {
            e.insert(
                store
                    .revision_poses(session_id, r)?
                    .iter()
                    .map(|(k, p)| (*k, convert::sim3(p)))
                    .collect(),
            );
        }
    }
    let rel = graph::odometry_relatives(&kfs, &|r, id| {
        revs.get(&r).and_then(|m| m.get(&id)).copied()
    });
    let revision = store.latest_revision(session_id)?;
    let latest = if revision > 0 {
        store
            .revision_poses(session_id, revision)?
            .iter()
            .map(|(k, p)| (*k, convert::sim3(p)))
            .collect()
    } else {
        HashMap::new()
    };
    Ok((kfs, rel, revision, latest))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{Depth, ImageFormat, Intrinsics, Pose, Session};
    use crate::store::StoredKeyframe;

    fn pose(x: f64) -> Pose {
        Pose::from_array([x, 0.1 * x, 0.0, 0.0, 0.0, 0.0, 1.0])
    }

    /// Retention keeps what the pose graph reads: with revisions 1–6 and keyframes sent with
    /// applied revisions 0, 0, 0, 2, 2, 3, pruning to the newest 2 deletes revision 1 and every
    /// pose of revision 2 but keyframe 2's (the odometry edge 2 → 3 reads it); the graph's inputs
    /// (relatives, latest revision and poses) and the trajectory are the same before and after.
    #[test]
    fn pruning_revisions_keeps_the_graph_inputs() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let intrinsics = Intrinsics::pinhole(500.0, 500.0, 320.0, 240.0, 640, 480);
        let s = Session::new("s", "s", "m", intrinsics, 0.0);
        store.create_session(&s, None).unwrap();
        let applied = [0, 0, 0, 2, 2, 3];
        for (k, a) in applied.iter().enumerate() {
            store
                .insert_keyframe(&StoredKeyframe {
                    session_id: "s".into(),
                    keyframe_id: k as u64,
                    timestamp: k as f64,
                    world_from_camera: pose(k as f64),
                    image_format: ImageFormat::Jpeg,
                    image: vec![k as u8; 8],
                    depth: Depth::None,
                    applied_revision: *a,
                    content_hash: vec![k as u8],
                    received_at: 0.0,
                })
                .unwrap();
        }
        for r in 1..=6 {
            let poses: Vec<KeyframePose> = (0..6)
                .map(|k| KeyframePose {
                    keyframe_id: k,
                    timestamp: k as f64,
                    world_from_camera: pose(k as f64 + 0.01 * r as f64),
                    scale: 1.0 + 0.001 * r as f64,
                })
                .collect();
            assert_eq!(store.add_revision("s", "test", &poses).unwrap(), r);
        }
        let before = session_graph_inputs(&store, "s").unwrap();
        let trajectory_before = trajectory(&store, "s").unwrap();
        let (revisions, poses) = store.prune_revisions(&["s".to_string()], 2).unwrap();
        assert_eq!(
            (revisions, poses),
            (1, 6 + 5),
            "revision 1, and revision 2 but one pose"
        );
        assert!(store.revision_poses("s", 1).unwrap().is_empty());
        let kept: Vec<u64> = store.revision_poses("s", 2).unwrap().into_keys().collect();
        assert_eq!(kept, [2]);
        assert_eq!(
            store.revision_poses("s", 3).unwrap().len(),
            6,
            "at and above the newest applied"
        );
        let after = session_graph_inputs(&store, "s").unwrap();
        assert_eq!(
            format!("{:?}", after.1),
            format!("{:?}", before.1),
            "odometry relatives"
        );
        assert_eq!(after.2, before.2);
        assert_eq!(
            format!("{:?}", after.3.get(&5)),
            format!("{:?}", before.3.get(&5))
        );
        assert_eq!(trajectory(&store, "s").unwrap(), trajectory_before);
        // Pruning again changes nothing.
        assert_eq!(
            store.prune_revisions(&["s".to_string()], 2).unwrap(),
            (0, 0)
        );
    }
}
