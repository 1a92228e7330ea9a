//! A place query on a request thread: the `top_k` keyframes of a map most similar to an image,
//! optionally verified (the query image lifted with its sparse depth, keyframes with their
//! neighbours).

use std::time::Instant;

use loopd_features::FeatureSet;
use loopd_geometry::SE3;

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
    if ctx.store.sessions(Some(&req.map))?.is_empty() {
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
    for (hit, h) in out.iter_mut().zip(hits) {
        let mj = lifted(ctx, &mut caches, &h.key.session_id, h.key.ordinal)?;
        let v = verify_lifted(query, mj.view(), &matcher, p)?;
        hit.verified = v.accepted;
        hit.inliers = v.inliers as u32;
        hit.keyframe_from_query = v.match_from_query.as_ref().map(convert::sim3_pose);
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
