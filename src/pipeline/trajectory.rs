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
