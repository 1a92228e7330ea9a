//! Lifting stored keyframes to 3-D for verification: their depth as sent, their neighbours
//! along the odometry, and the cache of the result.

use std::sync::Arc;
use std::time::Instant;

use loopd_features::FeatureSet;
use loopd_geometry::{Distortion, Pinhole, SE3, upper_median};

use super::caches::Caches;
use super::context::Context;
use super::describe::undistorted_points;
use super::glue::Glue;
use super::trajectory::session_graph_inputs;
use crate::config::{SparseDepthUse, VerifyParams};
use crate::domain::{Depth, Intrinsics};
use crate::error::{Error, Result};
use crate::loops::verify::{HostDepth, LiftedPoints, LiftedView, Triplet, lift};

/// A keyframe's features with its lifted 3-D points.
pub(crate) struct Lifted {
    pub features: Arc<FeatureSet>,
    pub points: LiftedPoints,
    pub camera: Pinhole,
    /// The points came from the client's depth image, not from triangulation.
    pub from_client_depth: bool,
}

impl Lifted {
    /// This keyframe as one side of a verification.
    pub fn view(&self) -> LiftedView<'_> {
        LiftedView {
            features: &self.features,
            lifted: &self.points,
            camera: &self.camera,
        }
    }
}

/// A keyframe's stored depth as verification uses it (`p.sparse_depth` decides what sparse
/// points do). Only `points` uses their positions, which are undistorted (clients send image
/// pixels; keypoints are undistorted).
pub(crate) fn host_depth(depth: Depth, k: &Intrinsics, p: &VerifyParams) -> Result<HostDepth> {
    Ok(match depth {
        Depth::None => HostDepth::None,
        Depth::Sparse(points) => {
            let positive = || points.iter().filter(|q| q.inverse_depth > 0.0);
            match (
                upper_median(positive().map(|q| q.inverse_depth as f64).collect()),
                p.sparse_depth,
            ) {
                (None, _) => HostDepth::None,
                (Some(m), SparseDepthUse::Seed) => HostDepth::SparseMedianInverse(m),
                (Some(m), SparseDepthUse::Scale) => HostDepth::SparseScale(m),
                (Some(_), SparseDepthUse::Points) => HostDepth::SparsePoints {
                    points: undistorted_points(k, positive()),
                    radius_px: p.sparse_radius_px,
                },
            }
        }
        Depth::Image { png, scale } => {
            let img = image::load_from_memory(&png)
                .map_err(|e| Error::Storage(format!("stored depth image: {e}")))?
                .to_luma16();
            let (w, h) = img.dimensions();
            HostDepth::Dense {
                width: w as usize,
                height: h as usize,
                depth: img
                    .pixels()
                    .map(|p| (p.0[0] as f64 / scale) as f32)
                    .collect(),
                distortion: Distortion::from_coefficients(&k.distortion),
            }
        }
    })
}

/// The keyframes that triangulate keyframe `ordinal` of `sid` (`ids`: the session's keyframe
/// ids), with their poses in its camera frame, chained from the odometry relatives
/// `rel[k] = k_from_(k+1)`: up to `neighbours` keyframes on each side (the triplet k−1, k, k+1
/// when it is 1). Keyframes without local features yet are left out.
fn triangulation_neighbours(
    ctx: &Context,
    caches: &mut Caches,
    sid: &str,
    ids: &[u64],
    ordinal: usize,
) -> Result<Vec<(Arc<FeatureSet>, SE3)>> {
    let rel = match caches.odometry.get(sid) {
        Some(r) if r.len() + 1 >= ids.len() => r.clone(),
        _ => {
            let (_, rel, _, _) = session_graph_inputs(&ctx.store, sid)?;
            caches.odometry.insert(sid.to_string(), rel.clone());
            rel
        }
    };
    let span = ctx.config.verification.neighbours.max(1);
    let mut out = Vec::new();
    let mut host_from = SE3::identity();
    for k in (ordinal.saturating_sub(span)..ordinal).rev() {
        let Some(r) = rel.get(k) else { break };
        // host_from_k = host_from_(k+1) · (k+1)_from_k.
        host_from = host_from.compose(&r.inverse().to_se3());
        if let Some(f) = caches.features(ctx, sid, ids[k])? {
            out.push((f, host_from));
        }
    }
    let mut host_from = SE3::identity();
    for (k, &kf) in ids.iter().enumerate().skip(ordinal + 1).take(span) {
        let Some(r) = rel.get(k - 1) else { break };
        // host_from_k = host_from_(k−1) · (k−1)_from_k.
        host_from = host_from.compose(&r.to_se3());
        if let Some(f) = caches.features(ctx, sid, kf)? {
            out.push((f, host_from));
        }
    }
    Ok(out)
}

/// Keyframe `ordinal` of session `sid` lifted to 3-D with its depth or its neighbours (cached).
pub(crate) fn lifted(
    ctx: &Context,
    caches: &mut Caches,
    sid: &str,
    ordinal: usize,
) -> Result<Arc<Lifted>> {
    let ids = caches.ids_past(ctx, sid, ordinal)?;
    let id = *ids.get(ordinal).ok_or_else(|| Error::NotFound {
        kind: "keyframe",
        id: format!("{sid}/#{ordinal}"),
    })?;
    let key = (sid.to_string(), id);
    if let Some(l) = caches.lifted.get(&key) {
        return Ok(l);
    }
    let info = caches.session(ctx, sid)?;
    let host = caches
        .features(ctx, sid, id)?
        .ok_or_else(|| Error::Internal(format!("keyframe {sid}/{id} has no local features yet")))?;
    let depth = host_depth(
        ctx.store.keyframe_depth(sid, id)?.unwrap_or(Depth::None),
        &info.intrinsics,
        &ctx.config.verification,
    )?;
    // A dense depth image lifts the keypoints by itself, as sparse points do with
    // `sparse_depth = "points"`: no neighbour is matched. Otherwise sparse depth seeds (and with
    // "scale" sizes) the triangulation. Only a dense image makes a loop "depth-lifted" (the
    // tighter `loop_sigma`): patch depths are the odometry's own estimates.
    let from_client_depth = matches!(depth, HostDepth::Dense { .. });
    let neighbours = if from_client_depth || matches!(depth, HostDepth::SparsePoints { .. }) {
        Vec::new()
    } else {
        triangulation_neighbours(ctx, caches, sid, &ids, ordinal)?
    };
    let t = Instant::now();
    let camera = info.intrinsics.ideal();
    let triplet = Triplet {
        host: &host,
        world_from_host: SE3::identity(),
        neighbours: neighbours.iter().map(|(f, p)| (f.as_ref(), *p)).collect(),
        depth,
        camera,
    };
    let points = lift(&triplet, &Glue::new(ctx), &ctx.config.verification)?;
    ctx.observe("lift", t.elapsed().as_secs_f64());
    let l = Arc::new(Lifted {
        features: host,
        points,
        camera,
        from_client_depth,
    });
    caches.lifted.insert(key, l.clone());
    Ok(l)
}
