//! The optimiser thread: after an accepted loop, the Sim(3) pose graph of the map's connected
//! sessions is solved and stored as new trajectory revisions, then streamed to clients.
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
use std::time::Instant;

use loopd_geometry::pose_graph::{self, Edge, EdgeKind, LoopStatus, PoseGraphParams, RobustKernel};
use loopd_geometry::{Matrix7, Sim3};

use super::{Shared, convert, lock, session_graph_inputs, trajectory};
use crate::config::OptimisationConfig;
use crate::domain::{Event, KeyframePose, LoopRecord, Session};
use crate::error::{Error, Result};
use crate::store::Alignment;

/// The optimiser loop.
pub(crate) fn run(sh: &Shared) {
    loop {
        let map = {
            let mut q = lock(&sh.queues);
            loop {
                if sh.stopping() {
                    return;
                }
                if let Some(m) = q.maps.pop_front() {
                    q.maps_queued.remove(&m);
                    q.optimising.insert(m.clone());
                    break m;
                }
                q = sh
                    .wake_optimiser
                    .wait_timeout(q, std::time::Duration::from_secs(1))
                    .map(|r| r.0)
                    .unwrap_or_else(|p| p.into_inner().0);
            }
        };
        let t = Instant::now();
        match optimise_map(sh, &map) {
            Ok(n) => {
                sh.observe("optimise", t.elapsed().as_secs_f64());
                tracing::info!(map = %map, sessions = n, seconds = t.elapsed().as_secs_f64(), "pose graph optimised");
            }
            Err(e) => tracing::error!(map = %map, error = %e, "pose graph optimisation failed"),
        }
        lock(&sh.queues).optimising.remove(&map);
    }
}

fn information(sigma: [f64; 3], step: f64) -> Matrix7 {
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
fn odometry_sigma(session: &Session, cfg: &OptimisationConfig) -> [f64; 3] {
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

struct SessionGraph {
    session: Session,
    ids: Vec<u64>,
    timestamps: Vec<f64>,
    rel: Vec<Sim3>,
    poses: Vec<Sim3>,
    median_step: f64,
}

/// Optimises every component of the map that holds a loop; returns the sessions updated.
fn optimise_map(sh: &Shared, map: &str) -> Result<usize> {
    let sessions = sh.store.sessions(Some(map))?;
    let loops = sh
        .store
        .map_loops(map, &["accepted", "downweighted", "outlier"])?;
    if loops.is_empty() {
        return Ok(0);
    }
    // Components by union-find over loops.
    let mut parent: HashMap<String, String> = sessions
        .iter()
        .map(|s| (s.id.clone(), s.id.clone()))
        .collect();
    for l in &loops {
        let (a, b) = (
            find(&mut parent, &l.session_id),
            find(&mut parent, &l.match_session_id),
        );
        if a != b {
            parent.insert(a, b);
        }
    }
    let mut components: HashMap<String, Vec<Session>> = HashMap::new();
    for s in &sessions {
        let root = find(&mut parent, &s.id);
        components.entry(root).or_default().push(s.clone());
    }
    let alignments: HashMap<String, Alignment> = sh
        .store
        .alignments(map)?
        .into_iter()
        .map(|a| (a.session_id.clone(), a))
        .collect();
    let mut updated = 0;
    for (_, mut comp) in components {
        comp.sort_by(|a, b| a.created_at.total_cmp(&b.created_at).then(a.id.cmp(&b.id)));
        let ids: Vec<&str> = comp.iter().map(|s| s.id.as_str()).collect();
        let comp_loops: Vec<&LoopRecord> = loops
            .iter()
            .filter(|l| ids.contains(&l.session_id.as_str()))
            .collect();
        if comp_loops.is_empty() {
            continue;
        }
        updated += optimise_component(sh, comp, &comp_loops, &alignments)?;
    }
    Ok(updated)
}

fn optimise_component(
    sh: &Shared,
    comp: Vec<Session>,
    loops: &[&LoopRecord],
    alignments: &HashMap<String, Alignment>,
) -> Result<usize> {
    let reference = comp[0].id.clone();
    let mut graphs: Vec<SessionGraph> = Vec::new();
    for s in comp {
        let (kfs, rel, _, latest) = session_graph_inputs(&sh.store, &s.id)?;
        if kfs.is_empty() {
            continue;
        }
        let optimised: Vec<Option<Sim3>> = kfs
            .iter()
            .map(|k| latest.get(&k.keyframe_id).copied())
            .collect();
        let poses = super::graph::chain(&kfs, &rel, &optimised);
        let mut steps: Vec<f64> = rel.iter().map(|r| r.translation.norm()).collect();
        steps.sort_by(f64::total_cmp);
        let median_step = steps.get(steps.len() / 2).copied().unwrap_or(1.0).max(1e-6);
        graphs.push(SessionGraph {
            ids: kfs.iter().map(|k| k.keyframe_id).collect(),
            timestamps: kfs.iter().map(|k| k.timestamp).collect(),
            session: s,
            rel,
            poses,
            median_step,
        });
    }
    if graphs.is_empty() {
        return Ok(0);
    }
    let index_of: HashMap<String, usize> = graphs
        .iter()
        .enumerate()
        .map(|(i, g)| (g.session.id.clone(), i))
        .collect();
    // A loop's graph, node and measurement on each side: (query graph, query node, match graph,
    // match node, match_from_query); `None` for a loop without a measurement or whose keyframes
    // are not in the graph.
    let endpoints = |l: &LoopRecord| -> Option<(usize, usize, usize, usize, Sim3)> {
        let meas = l.match_from_query.as_ref().map(convert::sim3)?;
        let gq = *index_of.get(&l.session_id)?;
        let gm = *index_of.get(&l.match_session_id)?;
        let nq = graphs[gq].ids.binary_search(&l.query_keyframe_id).ok()?;
        let nm = graphs[gm].ids.binary_search(&l.match_keyframe_id).ok()?;
        Some((gq, nq, gm, nm, meas))
    };
    // map_from_session for every session reachable from the reference through loops.
    let mut map_from: HashMap<String, Sim3> = HashMap::new();
    let mut new_alignments: Vec<Alignment> = Vec::new();
    map_from.insert(reference.clone(), Sim3::identity());
    for (sid, a) in alignments {
        if a.reference_session_id == reference && index_of.contains_key(sid) {
            map_from.insert(sid.clone(), convert::sim3(&a.map_from_session));
        }
    }
    let mut changed = true;
    while changed {
        changed = false;
        for l in loops {
            let Some((gq, nq, gm, nm, meas)) = endpoints(l) else {
                continue;
            };
            // Align the unaligned side through the aligned one. With `a_from_b` the measured
            // relative pose from side b's camera to side a's (match_from_query, or its inverse):
            // map_from_cam_b = map_from_A · T_A · a_from_b, and map_from_B = map_from_cam_b · T_B⁻¹.
            let (q, m) = (&l.session_id, &l.match_session_id);
            let (known, known_pose, new, new_pose, a_from_b) =
                match (map_from.contains_key(m), map_from.contains_key(q)) {
                    (true, false) => (m, graphs[gm].poses[nm], q, graphs[gq].poses[nq], meas),
                    (false, true) => (
                        q,
                        graphs[gq].poses[nq],
                        m,
                        graphs[gm].poses[nm],
                        meas.inverse(),
                    ),
                    _ => continue,
                };
            let a = map_from[known]
                .compose(&known_pose)
                .compose(&a_from_b)
                .compose(&new_pose.inverse());
            map_from.insert(new.clone(), a);
            new_alignments.push(Alignment {
                session_id: new.clone(),
                reference_session_id: reference.clone(),
                map_from_session: convert::sim3_pose(&a),
            });
            changed = true;
        }
    }
    // Nodes: aligned sessions only, reference first.
    let mut order: Vec<usize> = (0..graphs.len())
        .filter(|&g| map_from.contains_key(&graphs[g].session.id))
        .collect();
    order.sort_by_key(|&g| (graphs[g].session.id != reference, g));
    let mut offset: HashMap<usize, usize> = HashMap::new();
    let mut nodes: Vec<Sim3> = Vec::new();
    for &g in &order {
        offset.insert(g, nodes.len());
        let a = map_from[&graphs[g].session.id];
        nodes.extend(graphs[g].poses.iter().map(|p| a.compose(p)));
    }
    let cfg = &sh.config.optimisation;
    let mut edges: Vec<Edge> = Vec::new();
    for &g in &order {
        let info = information(
            odometry_sigma(&graphs[g].session, cfg),
            graphs[g].median_step,
        );
        for (k, z) in graphs[g].rel.iter().enumerate() {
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
    for l in loops {
        let Some((gq, nq, gm, nm, meas)) = endpoints(l) else {
            continue;
        };
        let (Some(oq), Some(om)) = (offset.get(&gq), offset.get(&gm)) else {
            continue;
        };
        let step = 0.5 * (graphs[gq].median_step + graphs[gm].median_step);
        edges.push(Edge {
            i: om + nm,
            j: oq + nq,
            i_from_j: meas,
            information: information(
                if l.depth_lifted {
                    cfg.loop_sigma
                } else {
                    cfg.loop_sigma_triangulated
                },
                step,
            ),
            kind: EdgeKind::Loop,
        });
        loop_ids.push(l.id);
    }
    if loop_ids.is_empty() {
        return Ok(0);
    }
    let params = PoseGraphParams {
        max_iterations: cfg.max_iterations,
        kernel: Some(RobustKernel::Cauchy {
            scale: cfg.cauchy_scale,
        }),
        rejection_chi2: (cfg.rejection_chi2 > 0.0).then_some(cfg.rejection_chi2),
        odometry_gate_chi2: (cfg.odometry_gate_chi2 > 0.0).then_some(cfg.odometry_gate_chi2),
        ..PoseGraphParams::default()
    };
    let result = pose_graph::optimize(&nodes, &edges, &params)
        .map_err(|e| Error::Internal(format!("pose graph: {e}")))?;
    let statuses: Vec<(u64, String, String)> = result
        .loops
        .iter()
        .zip(&loop_ids)
        .map(|(r, id)| {
            let (status, reason) = match r.status {
                LoopStatus::Accepted => ("accepted", String::new()),
                LoopStatus::DownWeighted => (
                    "downweighted",
                    format!(
                        "pose graph: χ² {:.2}, robust weight {:.3}",
                        r.chi2, r.weight
                    ),
                ),
                LoopStatus::Rejected => match r.innovation_chi2 {
                    Some(c) if params.odometry_gate_chi2.is_some_and(|g| c > g) => (
                        "outlier",
                        format!(
                            "pose graph: inconsistent with the odometry between its keyframes, \
                             innovation χ² {c:.1} above the gate {:.2}",
                            cfg.odometry_gate_chi2
                        ),
                    ),
                    _ => (
                        "outlier",
                        format!(
                            "pose graph: χ² {:.2} above the gate {:.2} after convergence",
                            r.chi2, cfg.rejection_chi2
                        ),
                    ),
                },
            };
            (*id, status.to_string(), reason)
        })
        .collect();
    let mut revisions = Vec::new();
    for &g in &order {
        let a_inv = map_from[&graphs[g].session.id].inverse();
        let poses: Vec<KeyframePose> = (0..graphs[g].ids.len())
            .map(|k| {
                let p = a_inv.compose(&result.poses[offset[&g] + k]);
                KeyframePose {
                    keyframe_id: graphs[g].ids[k],
                    timestamp: graphs[g].timestamps[k],
                    world_from_camera: convert::pose(&p.to_se3()),
                    scale: p.scale,
                }
            })
            .collect();
        revisions.push((graphs[g].session.id.clone(), poses));
    }
    let reason = format!(
        "pose graph: {} nodes, {} loops, {} iterations, cost {:.3e} → {:.3e}",
        nodes.len(),
        loop_ids.len(),
        result.iterations,
        result.initial_cost,
        result.final_cost
    );
    // Fault injection for the crash tests: hold the result this long before committing, so a
    // kill lands inside an optimisation. Unset in production.
    if let Some(ms) = std::env::var("LOOPD_FAULT_OPTIMISE_DELAY_MS")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    {
        std::thread::sleep(std::time::Duration::from_millis(ms));
    }
    sh.store
        .commit_optimisation(&revisions, &reason, &statuses, &new_alignments)?;
    sh.metrics.optimisations.inc();
    for (sid, _) in &revisions {
        let t = trajectory(&sh.store, sid)?;
        sh.events.publish(sid, Event::TrajectoryUpdated(t));
    }
    Ok(revisions.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    /// World-from-camera poses of a camera that pans out (1° and 1 cm per keyframe) and back,
    /// ending 3 cm beside where it started, and odometry that drifts 0.4° in roll per edge.
    fn there_and_back() -> (Vec<Sim3>, Vec<Sim3>) {
        let n = 41;
        let truth: Vec<Sim3> = (0..n)
            .map(|k| {
                let out = k.min(n - 1 - k) as f64;
                let yaw = out.to_radians();
                let side = 0.03 * k as f64 / (n - 1) as f64;
                Sim3::from_parts(
                    UnitQuaternion::from_euler_angles(0.0, yaw, 0.0),
                    Vector3::new(0.01 * out, 0.0, side),
                    1.0,
                )
            })
            .collect();
        let drift = Sim3::from_parts(
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4f64.to_radians()),
            Vector3::zeros(),
            1.0,
        );
        let mut odo = vec![truth[0]];
        for k in 1..n {
            let rel = truth[k - 1].inverse().compose(&truth[k]);
            odo.push(odo[k - 1].compose(&rel).compose(&drift));
        }
        (truth, odo)
    }

    /// Odometry edges `k ← k+1` measured from consecutive `poses`, all with `information`.
    fn chain_edges(poses: &[Sim3], information: Matrix7) -> Vec<Edge> {
        poses
            .windows(2)
            .enumerate()
            .map(|(k, w)| Edge {
                i: k,
                j: k + 1,
                i_from_j: w[0].inverse().compose(&w[1]),
                information,
                kind: EdgeKind::Odometry,
            })
            .collect()
    }

    fn errors(poses: &[Sim3], truth: &[Sim3]) -> (f64, f64) {
        let last = poses.len() - 1;
        let rot = poses[last]
            .rotation
            .angle_to(&truth[last].rotation)
            .to_degrees();
        let pos = poses
            .iter()
            .zip(truth)
            .map(|(p, t)| (p.translation - t.translation).norm())
            .sum::<f64>()
            / poses.len() as f64;
        (rot, pos)
    }

    /// A loop measured the way triangulation from a small baseline measures it (rotation right,
    /// translation 0 where the truth is 3 cm, scale 0.6): with the default
    /// `loop_sigma_triangulated` the pose graph follows its rotation, which removes most of the
    /// drift at the loop, and weighs its translation and scale so little that the positions end
    /// up better than the odometry's; the same loop with `loop_sigma` (for depth-lifted loops)
    /// pulls the positions towards its wrong translation. (That a triangulated loop between
    /// places metres apart still fails the χ² gate is
    /// `tests/it/pipeline.rs::perceptual_aliasing_does_not_corrupt_the_trajectory`.)
    #[test]
    fn a_triangulated_loop_corrects_rotation_without_pulling_positions() {
        let cfg = crate::config::Config::defaults()
            .unwrap()
            .pipeline
            .optimisation;
        let (truth, odo) = there_and_back();
        let last = odo.len() - 1;
        let step = 0.01;
        let mut edges = chain_edges(&odo, information(cfg.odometry_sigma, step));
        let true_rel = truth[0].inverse().compose(&truth[last]);
        let measured = Sim3::from_parts(true_rel.rotation, Vector3::zeros(), 0.6);
        let params = PoseGraphParams {
            kernel: None,
            rejection_chi2: None,
            ..PoseGraphParams::default()
        };
        let solve = |sigma: [f64; 3], edges: &mut Vec<Edge>| {
            edges.truncate(last);
            edges.push(Edge {
                i: 0,
                j: last,
                i_from_j: measured,
                information: information(sigma, step),
                kind: EdgeKind::Loop,
            });
            errors(
                &pose_graph::optimize(&odo, edges, &params).unwrap().poses,
                &truth,
            )
        };
        let (rot0, pos0) = errors(&odo, &truth);
        let (rot_t, pos_t) = solve(cfg.loop_sigma_triangulated, &mut edges);
        let (rot_d, pos_d) = solve(cfg.loop_sigma, &mut edges);
        eprintln!(
            "odometry {rot0:.2} deg / {pos0:.4} m; triangulated σ {rot_t:.2} / {pos_t:.4}; \
             depth σ {rot_d:.2} / {pos_d:.4}"
        );
        assert!(
            rot_t < 0.25 * rot0,
            "rotation at the loop: {rot_t:.2} of {rot0:.2} deg"
        );
        assert!(
            pos_t < 1.05 * pos0,
            "positions: {pos_t:.4} m, odometry {pos0:.4} m"
        );
        assert!(
            pos_d > 1.5 * pos_t,
            "depth σ {pos_d:.4} m, triangulated σ {pos_t:.4} m"
        );
    }

    /// A session's declared odometry noise replaces the server's σ for its edges. Odometry that
    /// drifts 3 mm sideways per 1 cm step, declared as the noisy front end it is, lets a loop
    /// with the right translation (weighted as a triangulated loop) pull the positions back;
    /// under the server's tight default the same loop barely moves them.
    #[test]
    fn declared_odometry_noise_weights_the_sessions_edges() {
        let cfg = crate::config::Config::defaults()
            .unwrap()
            .pipeline
            .optimisation;
        let (truth, _) = there_and_back();
        let last = truth.len() - 1;
        let drift = Sim3::from_parts(
            UnitQuaternion::identity(),
            Vector3::new(0.003, 0.0, 0.0),
            1.0,
        );
        let mut odo = vec![truth[0]];
        for k in 1..=last {
            let rel = truth[k - 1].inverse().compose(&truth[k]);
            odo.push(odo[k - 1].compose(&rel).compose(&drift));
        }
        let mut session = Session {
            id: "s".into(),
            name: "s".into(),
            map: "m".into(),
            intrinsics: crate::domain::Intrinsics {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
                distortion: Vec::new(),
                width: 640,
                height: 480,
            },
            created_at: 0.0,
            keyframe_count: truth.len() as u64,
            trajectory_revision: 0,
            odometry_noise: None,
        };
        let params = PoseGraphParams {
            kernel: None,
            rejection_chi2: None,
            ..PoseGraphParams::default()
        };
        let step = 0.01;
        let solve = |s: &Session| {
            let mut edges = chain_edges(&odo, information(odometry_sigma(s, &cfg), step));
            edges.push(Edge {
                i: 0,
                j: last,
                i_from_j: truth[0].inverse().compose(&truth[last]),
                information: information(cfg.loop_sigma_triangulated, step),
                kind: EdgeKind::Loop,
            });
            errors(
                &pose_graph::optimize(&odo, &edges, &params).unwrap().poses,
                &truth,
            )
            .1
        };
        let pos0 = errors(&odo, &truth).1;
        let pos_default = solve(&session);
        session.odometry_noise = Some(crate::domain::OdometryNoise {
            translation: 1.3,
            rotation_rad: 0.025,
            log_scale: 0.01,
        });
        let pos_declared = solve(&session);
        eprintln!(
            "odometry {pos0:.4} m; server σ {pos_default:.4} m; declared σ {pos_declared:.4} m"
        );
        assert!(pos_default > 0.8 * pos0, "{pos_default:.4} of {pos0:.4} m");
        assert!(
            pos_declared < 0.5 * pos0,
            "{pos_declared:.4} of {pos0:.4} m"
        );
    }
}
