//! The optimiser thread: after an accepted loop, the Sim(3) pose graph of each connected
//! component of the map ([`crate::loops::map_graph`]) is solved off the request path, stored as
//! new trajectory revisions in one transaction, then streamed to clients.

use std::collections::HashMap;
use std::time::Instant;

use loopd_geometry::pose_graph;

use super::context::Context;
use super::trajectory::{session_graph_inputs, trajectory};
use crate::config::OptimisationConfig;
use crate::domain::{Alignment, Event, LoopRecord, LoopStatus};
use crate::error::Result;
use crate::loops::{MapGraph, SessionChain};
use crate::store::Store;

/// The optimiser loop, until the pipeline stops.
pub(crate) fn run(ctx: &Context) {
    while let Some(map) = ctx.maps.take(ctx.stop_flag()) {
        let t = Instant::now();
        match optimise_map(ctx, &map) {
            Ok(n) => {
                ctx.observe("optimise", t.elapsed().as_secs_f64());
                tracing::info!(map = %map, sessions = n, seconds = t.elapsed().as_secs_f64(), "pose graph optimised");
            }
            // A session left the map meanwhile (moved or deleted): the change queued it again.
            Err(e @ crate::error::Error::NotFound { .. }) => {
                tracing::info!(map = %map, reason = %e, "optimisation dropped: the map changed")
            }
            Err(e) => tracing::error!(map = %map, error = %e, "pose graph optimisation failed"),
        }
        ctx.maps.done(&map, false);
    }
}

/// Optimises every component of the map that holds a loop; returns the sessions updated.
fn optimise_map(ctx: &Context, map: &str) -> Result<usize> {
    let mut updated = 0;
    for graph in map_graphs(&ctx.store, &ctx.config.optimisation, map)? {
        updated += optimise_graph(ctx, map, graph)?;
    }
    Ok(updated)
}

/// The pose graphs the optimiser solves for `map`: one per connected component of its sessions
/// that holds a loop in the graph (`loopd graph export` writes the same graphs).
pub(crate) fn map_graphs(
    store: &Store,
    cfg: &OptimisationConfig,
    map: &str,
) -> Result<Vec<MapGraph>> {
    let sessions = store.sessions(Some(map))?;
    let loops = store.map_loops(map, &LoopStatus::IN_GRAPH)?;
    if loops.is_empty() {
        return Ok(Vec::new());
    }
    let alignments: HashMap<String, Alignment> = store
        .alignments(map)?
        .into_iter()
        .map(|a| (a.session_id.clone(), a))
        .collect();
    let mut graphs = Vec::new();
    for comp in crate::loops::map_graph::components(&sessions, &loops) {
        let ids: Vec<&str> = comp.iter().map(|s| s.id.as_str()).collect();
        let comp_loops: Vec<&LoopRecord> = loops
            .iter()
            .filter(|l| ids.contains(&l.session_id.as_str()))
            .collect();
        if comp_loops.is_empty() {
            continue;
        }
        let reference = comp[0].id.clone();
        let mut chains = Vec::new();
        for s in comp {
            let (kfs, rel, _, latest) = session_graph_inputs(store, &s.id)?;
            chains.extend(SessionChain::new(s, &kfs, rel, &latest));
        }
        graphs.extend(MapGraph::assemble(
            chains,
            &reference,
            &comp_loops,
            &alignments,
            cfg,
        ));
    }
    Ok(graphs)
}

/// Solves one component's graph and commits the new revisions; returns the sessions updated.
fn optimise_graph(ctx: &Context, map: &str, graph: MapGraph) -> Result<usize> {
    let cfg = &ctx.config.optimisation;
    let result = pose_graph::optimize_from(
        &graph.nodes,
        &graph.edges,
        &MapGraph::params(cfg),
        &graph.settled_outliers,
    )?;
    let statuses = graph.statuses(&result, cfg);
    let revisions = graph.revisions(&result);
    // Fault injection for the crash tests: hold the result this long before committing, so a
    // kill lands inside an optimisation.
    super::fault_delay("LOOPD_FAULT_OPTIMISE_DELAY_MS");
    ctx.store.commit_optimisation(
        Some(map),
        &revisions,
        &graph.summary(&result),
        graph.loop_ids.iter().copied().max().unwrap_or(0),
        &statuses,
        &graph.new_alignments,
    )?;
    ctx.metrics.optimisations.inc();
    if cfg.keep_revisions > 0 {
        let ids: Vec<String> = revisions.iter().map(|(s, _)| s.clone()).collect();
        let (r, p) = ctx.store.prune_revisions(&ids, cfg.keep_revisions)?;
        ctx.metrics.pruned("revisions", r);
        ctx.metrics.pruned("poses", p);
    }
    for (sid, _) in &revisions {
        let t = trajectory(&ctx.store, sid)?;
        ctx.events.publish(sid, Event::TrajectoryUpdated(t));
    }
    Ok(revisions.len())
}
