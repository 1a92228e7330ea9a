//! A place query on a request thread: the `top_k` keyframes of a map most similar to an image,
//! optionally verified (the query image lifted with its sparse depth, keyframes with their
//! neighbours).

use std::collections::HashMap;
use std::time::Instant;

use loopd_features::FeatureSet;
use loopd_geometry::{SE3, Sim3};

use super::caches::Caches;
use super::context::Context;
use super::describe::{decode, extract, undistorted_points};
use super::glue::Glue;
use super::indices;
use super::lifting::lifted;
use super::place::PlaceMatch;
use crate::domain::{Intrinsics, PlaceHit, PlaceQuery};
use crate::error::{Error, Result};
use crate::loops::convert;
use crate::loops::verify::{
    HostDepth, LiftedPoints, LiftedView, Triplet, lift, two_view_fallback, verify_lifted,
};

/// Runs a place query against its map.
pub(crate) fn query_place(ctx: &Context, req: &PlaceQuery) -> Result<Vec<PlaceHit>> {
    let m = ctx.models()?;
    if ctx.store.map_summary(&req.map)?.is_none() {
        return Err(Error::NotFound {
            kind: "map",
            id: req.map.clone(),
        });
    }
    let img = decode(&req.image)?;
    let no_distortion = Intrinsics::pinhole(1.0, 1.0, 0.0, 0.0, 0, 0);
    let f = extract(
        ctx,
        m,
        &img,
        req.intrinsics.as_ref().unwrap_or(&no_distortion),
    )?;
    let t = Instant::now();
    let d = m.place.describe(&img, &f)?;
    ctx.observe("describe", t.elapsed().as_secs_f64());
    let k = if req.top_k == 0 { 5 } else { req.top_k };
    let hits = indices::search(ctx, &req.map, &d, k, &|_| true)?;
    let mut out: Vec<PlaceHit> = hits
        .iter()
        .map(|h| PlaceHit {
            session_id: h.key.session_id.clone(),
            keyframe_id: h.key.keyframe_id,
            score: h.score,
            verified: false,
            same_place: false,
            keyframe_from_query: None,
            map_from_camera: None,
            map_frame_session_id: String::new(),
            inliers: 0,
            reason: String::new(),
        })
        .collect();
    if req.verify {
        verify_hits(ctx, req, &f, &hits, &mut out)?;
    }
    Ok(out)
}

/// Verifies each hit against the query image, lifted with its sparse depth.
fn verify_hits(
    ctx: &Context,
    req: &PlaceQuery,
    f: &FeatureSet,
    hits: &[PlaceMatch],
    out: &mut [PlaceHit],
) -> Result<()> {
    let Some(intr) = &req.intrinsics else {
        return Err(Error::invalid(
            "intrinsics",
            "are required with verify=true (the query image is lifted to 3-D with them)",
        ));
    };
    let depth = HostDepth::SparsePoints {
        points: undistorted_points(intr, req.depth.iter()),
        radius_px: 4.0,
    };
    let matcher = Glue::new(ctx);
    let p = &ctx.config.verification;
    let camera = intr.ideal();
    let qpoints: LiftedPoints = lift(
        &Triplet {
            host: f,
            world_from_host: SE3::identity(),
            neighbours: Vec::new(),
            depth,
            camera,
        },
        &matcher,
        p,
    )?;
    let query = LiftedView {
        features: f,
        lifted: &qpoints,
        camera: &camera,
    };
    let mut caches = Caches::default();
    let mut frames = MapFrames::new(ctx, &req.map)?;
    for (hit, h) in out.iter_mut().zip(hits) {
        let mj = lifted(ctx, &mut caches, &h.key.session_id, h.key.ordinal)?;
        let v = verify_lifted(query, mj.view(), &matcher, p)?;
        hit.verified = v.accepted;
        hit.inliers = v.inliers as u32;
        hit.keyframe_from_query = v.match_from_query.as_ref().map(convert::sim3_pose);
        if let (true, Some(keyframe_from_query)) = (v.accepted, &v.match_from_query)
            && let Some((frame, map_from_keyframe)) =
                frames.map_from_keyframe(&h.key.session_id, h.key.keyframe_id)?
        {
            hit.map_from_camera = Some(convert::sim3_pose(
                &map_from_keyframe.compose(keyframe_from_query),
            ));
            hit.map_frame_session_id = frame;
        }
        let reason = match two_view_fallback(&v, f, &mj.features, &matcher, p)? {
            Some(c) => {
                hit.same_place = c.accepted;
                hit.inliers = c.inliers as u32;
                format!("{}; {}", v.reason, c.describe(p))
            }
            None => v.reason,
        };
        hit.reason = if req.depth.is_empty() && !v.accepted {
            format!("{reason} (send the query's sparse depth to lift it to 3-D)")
        } else {
            reason
        };
    }
    Ok(())
}

/// The map frame of each session of a map: its alignment and its latest trajectory, read once
/// per query.
struct MapFrames<'a> {
    ctx: &'a Context,
    /// map_from_session and the reference session of every aligned session.
    aligned: HashMap<String, (String, Sim3)>,
    /// Latest world_from_camera Sim(3) of each keyframe, per session read so far.
    poses: HashMap<String, HashMap<u64, Sim3>>,
}

impl<'a> MapFrames<'a> {
    fn new(ctx: &'a Context, map: &str) -> Result<Self> {
        let aligned = ctx
            .store
            .alignments(map)?
            .into_iter()
            .map(|a| {
                (
                    a.session_id,
                    (a.reference_session_id, convert::sim3(&a.map_from_session)),
                )
            })
            .collect();
        Ok(Self {
            ctx,
            aligned,
            poses: HashMap::new(),
        })
    }

    /// The frame's session and map_from_keyframe = map_from_session ∘ world_from_keyframe.
    fn map_from_keyframe(&mut self, sid: &str, keyframe_id: u64) -> Result<Option<(String, Sim3)>> {
        if !self.poses.contains_key(sid) {
            let t = super::trajectory(&self.ctx.store, sid)?;
            let poses = t
                .poses
                .iter()
                .map(|p| {
                    (
                        p.keyframe_id,
                        convert::sim3(&crate::domain::Sim3Pose {
                            pose: p.world_from_camera,
                            scale: p.scale,
                        }),
                    )
                })
                .collect();
            self.poses.insert(sid.to_string(), poses);
        }
        let Some(world_from_keyframe) = self.poses[sid].get(&keyframe_id) else {
            return Ok(None);
        };
        Ok(Some(match self.aligned.get(sid) {
            Some((reference, map_from_session)) => (
                reference.clone(),
                map_from_session.compose(world_from_keyframe),
            ),
            None => (sid.to_string(), *world_from_keyframe),
        }))
    }
}
