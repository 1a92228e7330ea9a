//! Query: a described keyframe's best place candidate in its map, the decision on it
//! ([`crate::loops::decide`]), and the verification of the pair the decision attempts; the query,
//! the selection state and the loop are committed together, then the loop is announced.

use std::time::Instant;

use super::caches::{Caches, SessionInfo};
use super::context::Context;
use super::indices;
use super::place::{PlaceDescriptor, PlaceKey};
use super::verification::verify_pair;
use crate::domain::{Event, LoopRecord, LoopStatus};
use crate::error::Result;
use crate::loops::{Candidate, QueryOutcome, SelectionParams, decide, excluded, suppressed};
use crate::store::{QueryRow, QueuedKeyframe};

fn selection_params(ctx: &Context) -> SelectionParams {
    SelectionParams {
        temporal_exclusion: ctx.config.temporal_exclusion,
        temporal_exclusion_secs: ctx.config.temporal_exclusion_secs,
        consecutive_hits: ctx.config.consecutive_hits,
        suppression_radius: ctx.config.suppression_radius,
        suppression_radius_secs: ctx.config.suppression_radius_secs,
        consistency_window: ctx.config.consistency_window,
    }
}

/// The best retrieved candidate of query `q` outside the temporal exclusion and the suppression
/// around accepted loops.
fn best_candidate(
    ctx: &Context,
    caches: &mut Caches,
    info: &SessionInfo,
    sid: &str,
    q: &QueuedKeyframe,
    d: &PlaceDescriptor,
    params: &SelectionParams,
) -> Result<Option<Candidate>> {
    let accepted = caches.accepted_loops(ctx, &info.map)?;
    let query = caches.stamp(ctx, sid, q.keyframe_id)?;
    let t = Instant::now();
    let keep = |k: &PlaceKey| {
        k.session_id != sid
            || !excluded(
                sid,
                query,
                &k.session_id,
                (k.ordinal, caches.timestamp_at(sid, k.ordinal)),
                params,
            )
    };
    let hits = indices::search(ctx, &info.map, d, ctx.config.top_k.max(1), &keep)?;
    ctx.observe("retrieve", t.elapsed().as_secs_f64());
    let mut out = None;
    for h in hits {
        let (ordinal, timestamp_s) = caches.stamp(ctx, &h.key.session_id, h.key.keyframe_id)?;
        let c = Candidate {
            session_id: h.key.session_id,
            keyframe_id: h.key.keyframe_id,
            ordinal,
            timestamp_s,
            score: h.score,
        };
        if !suppressed(sid, query, &c, &accepted, params) {
            out = Some(c);
            break;
        }
    }
    Ok(out)
}

/// Queries keyframe `q` of session `sid`.
pub(crate) fn query(
    ctx: &Context,
    caches: &mut Caches,
    info: &SessionInfo,
    sid: &str,
    q: &QueuedKeyframe,
) -> Result<()> {
    let model = ctx.model_id();
    let Some((dtype, bytes)) = ctx.store.descriptor(sid, q.keyframe_id, &model)? else {
        return Ok(());
    };
    let d = PlaceDescriptor::from_bytes(&dtype, &bytes)?;
    let params = selection_params(ctx);
    let best = best_candidate(ctx, caches, info, sid, q, &d, &params)?;
    let mut state = caches.selection(ctx, sid)?;
    let outcome = decide(&mut state, q.ordinal, q.keyframe_id, best, &params);
    let new_loop = match &outcome.attempt {
        Some((qo, qid, cand)) => Some(verify_pair(ctx, caches, sid, *qo, *qid, cand)?),
        None => None,
    };
    let row = query_row(sid, q.keyframe_id, model, &outcome);
    let json = serde_json::to_string(&state)?;
    let loop_id = ctx
        .store
        .record_query(&info.map, &row, &json, new_loop.as_ref())?;
    caches.selection.insert(sid.to_string(), state);
    ctx.metrics.keyframes_queried.inc();
    if let (Some(mut l), Some(id)) = (new_loop, loop_id) {
        l.id = id;
        announce(ctx, caches, info, l);
    }
    Ok(())
}

fn query_row(sid: &str, keyframe_id: u64, model_id: String, o: &QueryOutcome) -> QueryRow {
    QueryRow {
        session_id: sid.to_string(),
        keyframe_id,
        model_id,
        candidate: o
            .candidate
            .as_ref()
            .map(|c| (c.session_id.clone(), c.keyframe_id)),
        score: o.candidate.as_ref().map(|c| c.score),
        threshold: o.threshold,
        decision: o.decision,
    }
}

/// Counts, logs and (when accepted) streams a committed loop, and asks for an optimisation.
fn announce(ctx: &Context, caches: &mut Caches, info: &SessionInfo, l: LoopRecord) {
    ctx.metrics.count_loop(l.status);
    match l.status {
        LoopStatus::Accepted => {
            caches.accepted.remove(&info.map);
            tracing::info!(
                session = %l.session_id, query = l.query_keyframe_id, matched = %l.match_session_id,
                match_keyframe = l.match_keyframe_id, inliers = l.inliers, similarity = l.similarity,
                "loop accepted"
            );
            if l.match_session_id != l.session_id {
                ctx.events
                    .publish(&l.match_session_id, Event::LoopClosed(l.clone()));
            }
            ctx.events
                .publish(&l.session_id.clone(), Event::LoopClosed(l));
            ctx.request_optimisation(&info.map);
        }
        LoopStatus::Place => tracing::info!(
            session = %l.session_id, query = l.query_keyframe_id, matched = %l.match_session_id,
            match_keyframe = l.match_keyframe_id, inliers = l.inliers, similarity = l.similarity,
            "place recognised (two-view check; no metric transform, not in the pose graph)"
        ),
        _ => {
            tracing::debug!(session = %l.session_id, query = l.query_keyframe_id, reason = %l.reason, "loop rejected")
        }
    }
}
