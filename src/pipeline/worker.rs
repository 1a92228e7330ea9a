//! The worker thread: takes a session from the queue, describes a few of its keyframes, queries
//! the ones that are ready, and puts the session back while work is left. Every step ends in
//! committed transactions, so a restart resumes from the store.

use super::caches::Caches;
use super::context::Context;
use super::describe::describe;
use super::query::query;
use crate::error::{Error, Result};

/// Keyframes described, and queried, per step of one session (then the next session's turn).
const BATCH: u32 = 4;

/// The worker loop, until the pipeline stops.
pub(crate) fn run(ctx: &Context) {
    let mut caches = Caches::default();
    while let Some(sid) = ctx.sessions.take(ctx.stop_flag()) {
        let more = match step(ctx, &mut caches, &sid) {
            Ok(more) => more,
            Err(Error::NotFound { .. }) => false,
            Err(e) => {
                tracing::error!(session = %sid, error = %e, "pipeline step failed");
                false
            }
        };
        ctx.sessions.done(&sid, more);
    }
}

/// One step: describe up to [`BATCH`] keyframes, then query up to [`BATCH`] that are ready.
/// Returns whether more work is left.
fn step(ctx: &Context, caches: &mut Caches, sid: &str) -> Result<bool> {
    let generation = ctx.generation();
    if caches.generation != generation {
        // A session changed maps: what is cached of sessions, maps and selections may be stale.
        *caches = Caches::default();
        caches.generation = generation;
    }
    let info = caches.session(ctx, sid)?;
    let model = ctx.model_id();
    let ids = ctx.store.undescribed(sid, &model, BATCH)?;
    for id in &ids {
        if ctx.stopping() {
            return Ok(false);
        }
        describe(ctx, caches, &info, sid, *id, ctx.take_decoded(sid, *id))?;
    }
    let mut more = ids.len() == BATCH as usize;
    let (queue, n) = ctx.store.unqueried(sid, &model)?;
    let delay = ctx.config.query_delay;
    // Keyframes are described in order, so the described ones are a prefix. A query keyframe is
    // lifted (and the lift cached) with the DISK features of its next `neighbours` keyframes:
    // while description lags behind the stream, query it only once they are described, or it
    // would be lifted without them and what is verified would depend on the lag. When every
    // stored keyframe is described, the neighbours that exist are.
    let described = match ctx.store.undescribed(sid, &model, 1)?.first() {
        Some(&id) => Some(caches.ordinal(ctx, sid, id)?),
        None => None,
    };
    let span = ctx.config.verification.neighbours.max(1);
    let mut done = 0;
    for q in queue {
        let waits_for_neighbours = described.is_some_and(|d| q.ordinal + span >= d);
        if q.ordinal + delay >= n || waits_for_neighbours || ctx.stopping() {
            break;
        }
        query(ctx, caches, &info, sid, &q)?;
        done += 1;
        if done >= BATCH {
            more = true;
            break;
        }
    }
    Ok(more)
}
