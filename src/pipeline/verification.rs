//! Verify: the pair a query attempts, lifted from the store and checked by
//! [`crate::loops::verify`]; the loop record it makes.

use std::time::Instant;

use super::caches::Caches;
use super::context::Context;
use super::glue::Glue;
use super::lifting::lifted;
use crate::domain::LoopRecord;
use crate::error::Result;
use crate::loops::Candidate;
use crate::loops::convert;
use crate::loops::verify::{loop_outcome, two_view_fallback, verify_lifted};

/// Verifies query keyframe `(query_ordinal, query_id)` of `sid` against `cand`.
pub(crate) fn verify_pair(
    ctx: &Context,
    caches: &mut Caches,
    sid: &str,
    query_ordinal: usize,
    query_id: u64,
    cand: &Candidate,
) -> Result<LoopRecord> {
    let t = Instant::now();
    let qi = lifted(ctx, caches, sid, query_ordinal)?;
    let mj = lifted(ctx, caches, &cand.session_id, cand.ordinal)?;
    let matcher = Glue::new(ctx);
    let p = &ctx.config.verification;
    let v = verify_lifted(qi.view(), mj.view(), &matcher, p)?;
    // No 3-D geometry to fit a Sim(3) to (no depth, no baseline): the two-view place check.
    let two_view = two_view_fallback(&v, &qi.features, &mj.features, &matcher, p)?;
    ctx.observe("verify", t.elapsed().as_secs_f64());
    tracing::debug!(
        session = %sid, query = query_id, matched = cand.keyframe_id, lifted = ?v.lifted,
        pairs = v.pairs, inliers = v.inliers, accepted = v.accepted, two_view = ?two_view,
        "verification"
    );
    let o = loop_outcome(&v, two_view.as_ref(), p);
    Ok(LoopRecord {
        id: 0,
        session_id: sid.to_string(),
        query_keyframe_id: query_id,
        match_session_id: cand.session_id.clone(),
        match_keyframe_id: cand.keyframe_id,
        match_from_query: v.match_from_query.as_ref().map(convert::sim3_pose),
        inliers: o.inliers as u32,
        similarity: cand.score,
        status: o.status,
        reason: o.reason,
        depth_lifted: qi.from_client_depth && mj.from_client_depth,
    })
}
