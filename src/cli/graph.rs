//! `loopd graph optimize` (a g2o file through loopd's optimiser) and `loopd graph export` (the
//! pose graphs the server solves, from its store, as g2o).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, bail};
use clap::{Args, Subcommand, ValueEnum};
use loopd_geometry::g2o::{self, G2oGraph, Graph};
use loopd_geometry::pose_graph::{self, Robustness, half_chi2};
use loopd_geometry::{
    EdgeKind, LieGroup, LoopStatus, PoseGraphParams, PoseGraphResult, RelativeEdge, SE3,
};
use serde_json::json;

use crate::config::{Config, Overrides};
use crate::store::Store;

/// `loopd graph ...`.
#[derive(Subcommand)]
pub enum GraphCommand {
    /// Optimise a g2o pose graph (VERTEX_SE3:QUAT / EDGE_SE3:QUAT, or loopd's Sim(3) extension)
    /// and write the solution as g2o.
    Optimize(OptimizeArgs),
    /// Write the pose graphs the server solves for a map (or a session's map) as g2o.
    Export(ExportArgs),
}

/// Robustness against false loops (edges between non-consecutive ids, or `EDGE_SIM3_LOOP:QUAT`).
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum Robust {
    /// Plain least squares (GTSAM's and g2o's default).
    None,
    /// The server's treatment: an odometry-consistency gate, an annealed Cauchy kernel, then a
    /// χ² gate that rejects loops.
    Cauchy,
    /// Graduated non-convexity on a truncated least-squares cost (Yang et al. 2020).
    Gnc,
    /// The odometry-consistency gate, then GNC.
    GatedGnc,
    /// The largest set of pairwise-consistent loops (PCM, Mangelson et al. 2018), then GNC.
    PcmGnc,
}

/// `loopd graph optimize`.
#[derive(Args)]
pub struct OptimizeArgs {
    /// Input g2o file.
    pub input: PathBuf,
    /// Where to write the optimised graph (g2o; same edges, optimised vertices).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Robust treatment of loop edges.
    #[arg(long, value_enum, default_value_t = Robust::None)]
    pub robust: Robust,
    /// Levenberg–Marquardt iteration cap per solve (GTSAM's default is 100).
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Print the summary as one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `loopd graph export`.
#[derive(Args)]
pub struct ExportArgs {
    /// The map whose graphs to write.
    #[arg(long, conflicts_with = "session", required_unless_present = "session")]
    pub map: Option<String>,
    /// Or: the session whose map's graph to write (only its connected component).
    #[arg(long)]
    pub session: Option<String>,
    /// Server configuration file (for `data_dir` and the optimiser's σ).
    #[arg(long, env = "LOOPD_CONFIG")]
    pub config: Option<PathBuf>,
    /// Data directory of the store (overrides the configuration's).
    #[arg(long, env = "LOOPD_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    /// Output file; with several components, `-<k>` is inserted before the extension of all but
    /// the first. Default: standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write SE(3) (`VERTEX_SE3:QUAT` / `EDGE_SE3:QUAT`, scale dropped) for tools that do not
    /// read loopd's Sim(3) extension, such as g2o_viewer.
    #[arg(long)]
    pub se3: bool,
}

/// Runs a `loopd graph` subcommand.
///
/// # Errors
/// Unreadable or malformed input, a failed optimisation, an unknown map or session.
pub fn run(cmd: GraphCommand) -> anyhow::Result<()> {
    match cmd {
        GraphCommand::Optimize(a) => optimize(&a),
        GraphCommand::Export(a) => export(&a),
    }
}

fn params(robust: Robust, max_iterations: usize, dim: usize) -> PoseGraphParams {
    let r = match robust {
        Robust::None => Robustness::None,
        Robust::Cauchy => Robustness::Cauchy,
        Robust::Gnc => Robustness::Gnc,
        Robust::GatedGnc => Robustness::GatedGnc,
        Robust::PcmGnc => Robustness::PcmGnc,
    };
    PoseGraphParams {
        max_iterations,
        ..PoseGraphParams::with_robustness(r, dim)
    }
}

fn optimize(a: &OptimizeArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.input)
        .with_context(|| format!("cannot read {}", a.input.display()))?;
    let graph = g2o::parse(&text).with_context(|| format!("{}", a.input.display()))?;
    let t = Instant::now();
    let (summary, solved) = match &graph {
        G2oGraph::Se3(g) => {
            let r =
                pose_graph::optimize(&g.poses, &g.edges, &params(a.robust, a.max_iterations, 6))?;
            let summary = summarise(g, &r);
            (
                summary,
                G2oGraph::Se3(Graph {
                    poses: r.poses,
                    ..g.clone()
                }),
            )
        }
        G2oGraph::Sim3(g) => {
            let r =
                pose_graph::optimize(&g.poses, &g.edges, &params(a.robust, a.max_iterations, 7))?;
            let summary = summarise(g, &r);
            (
                summary,
                G2oGraph::Sim3(Graph {
                    poses: r.poses,
                    ..g.clone()
                }),
            )
        }
    };
    let seconds = t.elapsed().as_secs_f64();
    if let Some(out) = &a.out {
        write_atomically(out, &g2o::write(&solved))?;
    }
    let mut s = summary;
    s["seconds"] = json!(seconds);
    s["robust"] = json!(format!("{:?}", a.robust).to_lowercase());
    s["file"] = json!(a.input.display().to_string());
    if a.json {
        println!("{s}");
    } else {
        println!(
            "{}: {} nodes, {} edges ({} loops); error ½Σ rᵀΩr {:.6} → {:.6} in {} iterations, {:.3} s; loops flagged: {}",
            a.input.display(),
            s["nodes"],
            s["edges"],
            s["loops"],
            s["initial_error"].as_f64().unwrap_or(f64::NAN),
            s["final_error"].as_f64().unwrap_or(f64::NAN),
            s["iterations"],
            seconds,
            s["flagged"].as_array().map_or(0, Vec::len),
        );
        if let Some(out) = &a.out {
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

/// The summary of a solve: sizes, errors as GTSAM reports them (½ Σ rᵀΩr over every edge, the
/// flagged loops included), iterations, and the loops not accepted as `[id_i, id_j, status]`.
fn summarise<G: LieGroup<D>, const D: usize>(
    g: &Graph<G, D>,
    r: &PoseGraphResult<G>,
) -> serde_json::Value {
    let flagged: Vec<serde_json::Value> = r
        .loops
        .iter()
        .filter(|l| l.status != LoopStatus::Accepted)
        .map(|l| {
            let e = &g.edges[l.edge];
            json!([
                g.ids[e.i],
                g.ids[e.j],
                format!("{:?}", l.status).to_lowercase()
            ])
        })
        .collect();
    json!({
        "group": if D == 6 { "se3" } else { "sim3" },
        "nodes": g.poses.len(),
        "edges": g.edges.len(),
        "loops": g.edges.iter().filter(|e| e.kind == EdgeKind::Loop).count(),
        "initial_error": half_chi2(&g.poses, &g.edges),
        "final_error": half_chi2(&r.poses, &g.edges),
        "iterations": r.iterations,
        "flagged": flagged,
    })
}

/// Writes `text` to a temporary file beside `path`, then renames it over `path`.
fn write_atomically(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("g2o.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

fn export(a: &ExportArgs) -> anyhow::Result<()> {
    let config = Config::resolve(&Overrides {
        config: a.config.clone(),
        data_dir: a.data_dir.clone(),
        ..Overrides::default()
    })?;
    let db = config.server.data_dir.join(crate::store::DATABASE_FILE);
    if !db.exists() {
        bail!(
            "no loopd database at {}: pass --data-dir (or --config) of the server's store",
            db.display()
        );
    }
    let store = Store::open(&config.server.data_dir)?;
    let (map, session) = match (&a.map, &a.session) {
        (Some(m), _) => (m.clone(), None),
        (None, Some(s)) => {
            let found = store
                .session(s)?
                .with_context(|| format!("no session {s} in {}", db.display()))?;
            (found.map, Some(s.clone()))
        }
        (None, None) => bail!("pass --map NAME or --session ID"),
    };
    let graphs = crate::pipeline::map_graphs(&store, &config.pipeline.optimisation, &map)?;
    let graphs: Vec<_> = graphs
        .into_iter()
        .filter(|g| match &session {
            Some(s) => g.node_names().iter().any(|(sid, _)| sid == s),
            None => true,
        })
        .collect();
    if graphs.is_empty() {
        bail!(
            "map {map} holds no loop in its pose graph yet{}: the optimiser has no graph to solve \
             (a session's loops and their status: `curl .../v1/sessions/ID/loops`)",
            session.map_or(String::new(), |s| format!(" (session {s})"))
        );
    }
    for (k, graph) in graphs.iter().enumerate() {
        let names = graph.node_names();
        let mut text = format!(
            "# loopd pose graph of map {map}, component {k}: {} nodes, {} edges\n",
            graph.nodes.len(),
            graph.edges.len()
        );
        for (n, (sid, kf)) in names.iter().enumerate() {
            text.push_str(&format!("# node {n} session {sid} keyframe {kf}\n"));
        }
        let ids: Vec<u64> = (0..graph.nodes.len() as u64).collect();
        let body = if a.se3 {
            g2o::write(&G2oGraph::Se3(Graph {
                ids,
                poses: graph.nodes.iter().map(|p| p.to_se3()).collect(),
                edges: graph.edges.iter().map(se3_edge).collect(),
            }))
        } else {
            g2o::write(&G2oGraph::Sim3(Graph {
                ids,
                poses: graph.nodes.clone(),
                edges: graph.edges.clone(),
            }))
        };
        text.push_str(&body);
        match &a.out {
            None => print!("{text}"),
            Some(out) => {
                let path = if k == 0 {
                    out.clone()
                } else {
                    numbered(out, k)
                };
                write_atomically(&path, &text)?;
                eprintln!("wrote {} ({} nodes)", path.display(), graph.nodes.len());
            }
        }
    }
    Ok(())
}

/// A Sim(3) edge as SE(3): the measured rotation and translation, the information of `[ρ, ω]`
/// (the σ row and column dropped).
fn se3_edge(e: &loopd_geometry::Edge) -> RelativeEdge<SE3, 6> {
    RelativeEdge {
        i: e.i,
        j: e.j,
        i_from_j: e.i_from_j.to_se3(),
        information: e.information.fixed_view::<6, 6>(0, 0).into_owned(),
        kind: e.kind,
    }
}

/// `a/b.g2o` → `a/b-k.g2o`.
fn numbered(path: &Path, k: usize) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let name = match path.extension() {
        Some(ext) => format!("{stem}-{k}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{k}"),
    };
    path.with_file_name(name)
}
