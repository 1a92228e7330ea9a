//! Assembling the Sim(3) pose graph of a map from what its sessions sent, and reading the
//! solution back as loop statuses and trajectory revisions. No I/O: the optimiser thread
//! (`pipeline::optimise`) loads the inputs from the store and commits what this returns.
//!
//! Graph of one connected component (sessions linked by accepted inter-session loops):
//! * nodes: every keyframe of every session, in the map frame (`map_from_session · T_k`); the
//!   component's reference session is its oldest, whose world frame is the map frame; its first
//!   keyframe is the gauge;
//! * odometry edges between consecutive keyframes of a session, measured by the latest client
//!   poses ([`super::graph::odometry_relatives`]), information `diag(1/σ²)` with the
//!   translation σ relative to the session's median keyframe step (monocular units are
//!   arbitrary); σ is what the session's client declared (`CreateSessionRequest.odometry_noise`)
//!   or else the server's `odometry_sigma`. The balance of odometry and loop σ decides how far
//!   a loop moves the trajectory: on TUM fr1_rpy the server's tight default (0.1 steps) let the
//!   loops of `loopd-client run` move its ATE by under 0.3 mm, its declared 1.3 steps by 1–10 mm;
//! * loop edges `match ← query` with the measured Sim(3), every one kept as measured, with a
//!   Cauchy kernel and a χ² gate (`loopd_geometry::pose_graph`); information from `loop_sigma`
//!   when both keyframes were lifted with the client's depth images, else from
//!   `loop_sigma_triangulated` (a weak translation and scale: triangulation from a small
//!   baseline measures them poorly). Before the solve, a loop within one session whose
//!   innovation against the odometry chain between its keyframes exceeds `odometry_gate_chi2`
//!   is rejected (`loopd_geometry::pose_graph::consistency`): with loosely declared odometry,
//!   mutually consistent aliased loops could otherwise bend the chain by metres.
//!
//! A session joins the component through the first accepted loop to an aligned session:
//! `map_from_B = map_from_A · T_A(j) · (j_from_i) · T_B(i)⁻¹`.

use std::collections::HashMap;

use loopd_geometry::pose_graph::{
    Edge, EdgeKind, LoopStatus as GraphLoopStatus, PoseGraphParams, PoseGraphResult, RobustKernel,
};
use loopd_geometry::{Matrix7, Sim3, upper_median};

use super::convert;
use super::graph::{KeyframeOdometry, current_poses};
use crate::config::OptimisationConfig;
use crate::domain::{Alignment, KeyframePose, LoopRecord, LoopStatus, Session};

/// Information matrix `diag(1/σ²)` of an edge with `sigma = [translation in units of `step`,
/// rotation rad, log-scale]` (tangent order `[ρ, ω, σ]`).
pub fn information(sigma: [f64; 3], step: f64) -> Matrix7 {
    let st = (sigma[0] * step).max(1e-9);
    let mut m = Matrix7::zeros();
    for i in 0..3 {
        m[(i, i)] = 1.0 / (st * st);
        m[(i + 3, i + 3)] = 1.0 / (sigma[1] * sigma[1]).max(1e-18);
    }
    m[(6, 6)] = 1.0 / (sigma[2] * sigma[2]).max(1e-18);
    m
}

/// The σ of a session's odometry edges: what its client declared, else the server's
/// `odometry_sigma`.
pub fn odometry_sigma(session: &Session, cfg: &OptimisationConfig) -> [f64; 3] {
    session
        .odometry_noise
        .map_or(cfg.odometry_sigma, |n| n.sigma())
}

fn find(parent: &mut HashMap<String, String>, x: &str) -> String {
    let mut r = x.to_string();
    while let Some(p) = parent.get(&r) {
        if *p == r {
            break;
        }
        r = p.clone();
    }
    r
}

/// The map's sessions grouped into connected components by `loops` (union-find), each sorted
/// oldest first (its first session is the component's reference).
pub fn components(sessions: &[Session], loops: &[LoopRecord]) -> Vec<Vec<Session>> {
    let mut parent: HashMap<String, String> = sessions
        .iter()
        .map(|s| (s.id.clone(), s.id.clone()))
        .collect();
    for l in loops {
        let (a, b) = (
            find(&mut parent, &l.session_id),
            find(&mut parent, &l.match_session_id),
        );
        if a != b {
            parent.insert(a, b);
        }
    }
    let mut by_root: HashMap<String, Vec<Session>> = HashMap::new();
    for s in sessions {
        let root = find(&mut parent, &s.id);
        by_root.entry(root).or_default().push(s.clone());
    }
    by_root
        .into_values()
        .map(|mut comp| {
            comp.sort_by(|a, b| a.created_at.total_cmp(&b.created_at).then(a.id.cmp(&b.id)));
            comp
        })
        .collect()
}

/// One session's keyframe chain: ids, timestamps, odometry relatives and current poses.
#[derive(Debug, Clone)]
pub struct SessionChain {
    /// The session.
    pub session: Session,
    /// Keyframe ids in order.
    pub ids: Vec<u64>,
    /// Their timestamps, seconds.
    pub timestamps: Vec<f64>,
    /// Odometry relatives `(k−1)_from_k`.
    pub rel: Vec<Sim3>,
    /// Current poses (latest revision, chained by odometry after it), session frame.
    pub poses: Vec<Sim3>,
    /// Median length of a keyframe step (≥ 1e-6; 1 with a single keyframe).
    pub median_step: f64,
}

impl SessionChain {
    /// From a session's odometry, relatives and latest revision poses; `None` without keyframes.
    pub fn new(
        session: Session,
        kfs: &[KeyframeOdometry],
        rel: Vec<Sim3>,
        latest: &HashMap<u64, Sim3>,
    ) -> Option<Self> {
        if kfs.is_empty() {
            return None;
        }
        let poses = current_poses(kfs, &rel, latest);
        let steps: Vec<f64> = rel.iter().map(|r| r.translation.norm()).collect();
        let median_step = upper_median(steps).unwrap_or(1.0).max(1e-6);
        Some(Self {
            ids: kfs.iter().map(|k| k.keyframe_id).collect(),
            timestamps: kfs.iter().map(|k| k.timestamp).collect(),
            session,
            rel,
            poses,
            median_step,
        })
    }
}

/// A loop's chain, node and measurement on each side.
struct Endpoints {
    query_chain: usize,
    query_node: usize,
    match_chain: usize,
    match_node: usize,
    match_from_query: Sim3,
}

/// The pose graph of one component, ready to solve.
pub struct MapGraph {
    chains: Vec<SessionChain>,
    /// Chains in the graph (aligned ones), reference first.
    order: Vec<usize>,
    /// First node of each chain in `order`.
    offset: HashMap<usize, usize>,
    /// map_from_session of every aligned session.
    map_from: HashMap<String, Sim3>,
    /// Nodes in the map frame.
    pub nodes: Vec<Sim3>,
    /// Odometry then loop edges.
    pub edges: Vec<Edge>,
    /// The loop id of each loop edge, in edge order.
    pub loop_ids: Vec<u64>,
    /// Edge indices of the loops the previous optimisation rejected (stored as `outlier`): the
    /// solve is warm-started at the latest revision, and these do not set where its annealing
    /// starts ([`loopd_geometry::pose_graph::optimize_from`]).
    pub settled_outliers: Vec<usize>,
    /// Sessions aligned for the first time by this graph.
    pub new_alignments: Vec<Alignment>,
}

fn endpoints(
    chains: &[SessionChain],
    index_of: &HashMap<String, usize>,
    l: &LoopRecord,
) -> Option<Endpoints> {
    let match_from_query = l.match_from_query.as_ref().map(convert::sim3)?;
    let gq = *index_of.get(&l.session_id)?;
    let gm = *index_of.get(&l.match_session_id)?;
    Some(Endpoints {
        query_chain: gq,
        query_node: chains[gq].ids.binary_search(&l.query_keyframe_id).ok()?,
        match_chain: gm,
        match_node: chains[gm].ids.binary_search(&l.match_keyframe_id).ok()?,
        match_from_query,
    })
}

/// `map_from_session` of every session reachable from `reference` through `loops`: the stored
/// `alignments` to this reference, then sessions joined through the first loop to an aligned
/// one, `map_from_B = map_from_A · T_A(j) · (j_from_i) · T_B(i)⁻¹`. Returns the map and the
/// alignments that are new.
fn align(
    chains: &[SessionChain],
    index_of: &HashMap<String, usize>,
    reference: &str,
    loops: &[&LoopRecord],
    alignments: &HashMap<String, Alignment>,
) -> (HashMap<String, Sim3>, Vec<Alignment>) {
    let mut map_from: HashMap<String, Sim3> = HashMap::new();
    let mut new_alignments: Vec<Alignment> = Vec::new();
    map_from.insert(reference.to_string(), Sim3::identity());
    for (sid, a) in alignments {
        if a.reference_session_id == reference && index_of.contains_key(sid) {
            map_from.insert(sid.clone(), convert::sim3(&a.map_from_session));
        }
    }
    let mut changed = true;
    while changed {
        changed = false;
        for l in loops {
            let Some(e) = endpoints(chains, index_of, l) else {
                continue;
            };
            let q_pose = chains[e.query_chain].poses[e.query_node];
            let m_pose = chains[e.match_chain].poses[e.match_node];
            // Align the unaligned side through the aligned one. With `a_from_b` the measured
            // relative pose from side b's camera to side a's (match_from_query, or its inverse):
            // map_from_cam_b = map_from_A · T_A · a_from_b, and map_from_B = map_from_cam_b · T_B⁻¹.
            let (q, m) = (&l.session_id, &l.match_session_id);
            let (known, known_pose, new, new_pose, a_from_b) =
                match (map_from.contains_key(m), map_from.contains_key(q)) {
                    (true, false) => (m, m_pose, q, q_pose, e.match_from_query),
                    (false, true) => (q, q_pose, m, m_pose, e.match_from_query.inverse()),
                    _ => continue,
                };
            let a = map_from[known]
                .compose(&known_pose)
                .compose(&a_from_b)
                .compose(&new_pose.inverse());
            map_from.insert(new.clone(), a);
            new_alignments.push(Alignment {
                session_id: new.clone(),
                reference_session_id: reference.to_string(),
                map_from_session: convert::sim3_pose(&a),
            });
            changed = true;
        }
    }
    (map_from, new_alignments)
}

impl MapGraph {
    /// The graph of a component whose reference session is `reference` (its oldest): nodes of
    /// the aligned sessions in the map frame, odometry edges weighted by each session's σ, and
    /// one loop edge per measured loop between aligned sessions. `None` when no loop edge
    /// results.
    pub fn assemble(
        chains: Vec<SessionChain>,
        reference: &str,
        loops: &[&LoopRecord],
        alignments: &HashMap<String, Alignment>,
        cfg: &OptimisationConfig,
    ) -> Option<Self> {
        if chains.is_empty() {
            return None;
        }
        let index_of: HashMap<String, usize> = chains
            .iter()
            .enumerate()
            .map(|(i, g)| (g.session.id.clone(), i))
            .collect();
        let (map_from, new_alignments) = align(&chains, &index_of, reference, loops, alignments);
        // Nodes: aligned sessions only, reference first.
        let mut order: Vec<usize> = (0..chains.len())
            .filter(|&g| map_from.contains_key(&chains[g].session.id))
            .collect();
        order.sort_by_key(|&g| (chains[g].session.id != reference, g));
        let mut offset: HashMap<usize, usize> = HashMap::new();
        let mut nodes: Vec<Sim3> = Vec::new();
        for &g in &order {
            offset.insert(g, nodes.len());
            let a = map_from[&chains[g].session.id];
            nodes.extend(chains[g].poses.iter().map(|p| a.compose(p)));
        }
        let mut edges: Vec<Edge> = Vec::new();
        for &g in &order {
            let info = information(
                odometry_sigma(&chains[g].session, cfg),
                chains[g].median_step,
            );
            for (k, z) in chains[g].rel.iter().enumerate() {
                edges.push(Edge {
                    i: offset[&g] + k,
                    j: offset[&g] + k + 1,
                    i_from_j: *z,
                    information: info,
                    kind: EdgeKind::Odometry,
                });
            }
        }
        let mut loop_ids: Vec<u64> = Vec::new();
        let mut settled_outliers = Vec::new();
        for l in loops {
            let Some(e) = endpoints(&chains, &index_of, l) else {
                continue;
            };
            let (Some(oq), Some(om)) = (offset.get(&e.query_chain), offset.get(&e.match_chain))
            else {
                continue;
            };
            let step =
                0.5 * (chains[e.query_chain].median_step + chains[e.match_chain].median_step);
            let sigma = if l.depth_lifted {
                cfg.loop_sigma
            } else {
                cfg.loop_sigma_triangulated
            };
            if l.status == LoopStatus::Outlier {
                settled_outliers.push(edges.len());
            }
            edges.push(Edge {
                i: om + e.match_node,
                j: oq + e.query_node,
                i_from_j: e.match_from_query,
                information: information(sigma, step),
                kind: EdgeKind::Loop,
            });
            loop_ids.push(l.id);
        }
        if loop_ids.is_empty() {
            return None;
        }
        Some(Self {
            chains,
            order,
            offset,
            map_from,
            nodes,
            edges,
            loop_ids,
            settled_outliers,
            new_alignments,
        })
    }

    /// `(session id, keyframe id)` of every node, in node order.
    pub fn node_names(&self) -> Vec<(&str, u64)> {
        self.order
            .iter()
            .flat_map(|&g| {
                let c = &self.chains[g];
                c.ids.iter().map(move |&k| (c.session.id.as_str(), k))
            })
            .collect()
    }

    /// The solver settings of `cfg`: a Cauchy kernel on loop edges, the χ² gates.
    pub fn params(cfg: &OptimisationConfig) -> PoseGraphParams {
        PoseGraphParams {
            max_iterations: cfg.max_iterations,
            kernel: Some(RobustKernel::Cauchy {
                scale: cfg.cauchy_scale,
            }),
            rejection_chi2: (cfg.rejection_chi2 > 0.0).then_some(cfg.rejection_chi2),
            odometry_gate_chi2: (cfg.odometry_gate_chi2 > 0.0).then_some(cfg.odometry_gate_chi2),
            ..PoseGraphParams::default()
        }
    }

    /// Each loop's new status and reason after the solve.
    pub fn statuses(
        &self,
        result: &PoseGraphResult,
        cfg: &OptimisationConfig,
    ) -> Vec<(u64, LoopStatus, String)> {
        let gate = Self::params(cfg).odometry_gate_chi2;
        result
            .loops
            .iter()
            .zip(&self.loop_ids)
            .map(|(r, id)| {
                let (status, reason) = match r.status {
                    GraphLoopStatus::Accepted => (LoopStatus::Accepted, String::new()),
                    GraphLoopStatus::DownWeighted => (
                        LoopStatus::DownWeighted,
                        format!(
                            "pose graph: χ² {:.2}, robust weight {:.3}",
                            r.chi2, r.weight
                        ),
                    ),
                    GraphLoopStatus::Rejected => match r.innovation_chi2 {
                        Some(c) if gate.is_some_and(|g| c > g) => (
                            LoopStatus::Outlier,
                            format!(
                                "pose graph: inconsistent with the odometry between its keyframes, \
                                 innovation χ² {c:.1} above the gate {:.2}",
                                cfg.odometry_gate_chi2
                            ),
                        ),
                        _ => (
                            LoopStatus::Outlier,
                            format!(
                                "pose graph: χ² {:.2} above the gate {:.2} after convergence",
                                r.chi2, cfg.rejection_chi2
                            ),
                        ),
                    },
                };
                (*id, status, reason)
            })
            .collect()
    }

    /// The new revision of every session in the graph: its optimised poses back in its own
    /// frame (`map_from_session⁻¹ · node`).
    pub fn revisions(&self, result: &PoseGraphResult) -> Vec<(String, Vec<KeyframePose>)> {
        self.order
            .iter()
            .map(|&g| {
                let c = &self.chains[g];
                let a_inv = self.map_from[&c.session.id].inverse();
                let poses = (0..c.ids.len())
                    .map(|k| {
                        let p = a_inv.compose(&result.poses[self.offset[&g] + k]);
                        KeyframePose {
                            keyframe_id: c.ids[k],
                            timestamp: c.timestamps[k],
                            world_from_camera: convert::pose(&p.to_se3()),
                            scale: p.scale,
                        }
                    })
                    .collect();
                (c.session.id.clone(), poses)
            })
            .collect()
    }

    /// The revision's reason: graph size and the solve's cost.
    pub fn summary(&self, result: &PoseGraphResult) -> String {
        format!(
            "pose graph: {} nodes, {} loops, {} iterations, cost {:.3e} → {:.3e}",
            self.nodes.len(),
            self.loop_ids.len(),
            result.iterations,
            result.initial_cost,
            result.final_cost
        )
    }
}

#[cfg(test)]
mod tests;
