//! The g2o text format of pose graphs: `VERTEX_SE3:QUAT` / `EDGE_SE3:QUAT` as g2o, GTSAM and the
//! standard benchmarks write them, and a Sim(3) extension for loopd's own graphs.
//!
//! Lines (whitespace-separated; `#` starts a comment; blank lines are skipped):
//! - `VERTEX_SE3:QUAT id x y z qx qy qz qw` — the initial `world_from_node`.
//! - `EDGE_SE3:QUAT i j x y z qx qy qz qw I₁₁ I₁₂ … I₁₆ I₂₂ … I₆₆` — the measured `i_from_j` and
//!   the 21 upper-triangular entries (row by row) of the 6×6 information matrix, translation
//!   first (`[ρ, ω]`, the crate's SE(3) tangent order). The matrix weighs the residual
//!   `Log(z⁻¹·T_i⁻¹·T_j)` directly, as GTSAM's `readG2o` + `BetweenFactor<Pose3>` do (g2o itself
//!   applies it to `[t, q_xyz]` of the error transform, `q_xyz ≈ ω/2`). An edge between consecutive ids (`|i − j| = 1`) is odometry, any
//!   other a loop (which the robust kernel applies to).
//! - `VERTEX_SIM3:QUAT id x y z qx qy qz qw s` and `EDGE_SIM3:QUAT i j x y z qx qy qz qw s` + 28
//!   upper-triangular entries of the 7×7 information matrix in `[ρ, ω, σ]` order (loopd's
//!   extension; `EDGE_SIM3_LOOP:QUAT` marks a loop, `EDGE_SIM3:QUAT` odometry). Scale `s > 0`.
//! - `FIX id` — the gauge: that node is held fixed (at most one; default: the smallest id).
//!
//! Nodes are numbered 0.. in the returned graph with the gauge first and the others by id;
//! [`Graph::ids`] keeps the file's ids, which [`write`] writes back. A file holds either SE(3) or
//! Sim(3) lines, not both. Quaternions are normalised on reading.

use std::collections::HashMap;
use std::fmt::Write as _;

use nalgebra::{Quaternion, SMatrix, UnitQuaternion, Vector3};

use crate::lie::LieGroup;
use crate::pose_graph::{EdgeKind, RelativeEdge};
use crate::se3::SE3;
use crate::sim3::Sim3;

/// A g2o pose graph over the group `G` (dimension `D`), node 0 being the gauge.
#[derive(Clone, Debug, PartialEq)]
pub struct Graph<G, const D: usize> {
    /// The file's vertex id of each node.
    pub ids: Vec<u64>,
    /// Initial `world_from_node` of each node.
    pub poses: Vec<G>,
    /// Edges between node indices.
    pub edges: Vec<RelativeEdge<G, D>>,
}

/// A parsed g2o file: SE(3) (the standard benchmarks) or Sim(3) (loopd's extension).
#[derive(Clone, Debug, PartialEq)]
pub enum G2oGraph {
    /// `VERTEX_SE3:QUAT` / `EDGE_SE3:QUAT`.
    Se3(Graph<SE3, 6>),
    /// `VERTEX_SIM3:QUAT` / `EDGE_SIM3:QUAT` / `EDGE_SIM3_LOOP:QUAT`.
    Sim3(Graph<Sim3, 7>),
}

/// A line of a g2o file that cannot be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("g2o line {line}: {reason}")]
pub struct G2oError {
    /// 1-based line number (0: the file as a whole).
    pub line: usize,
    /// What is wrong and what is expected instead.
    pub reason: String,
}

fn err(line: usize, reason: impl Into<String>) -> G2oError {
    G2oError {
        line,
        reason: reason.into(),
    }
}

/// The group-specific half of the format.
trait Element<const D: usize>: LieGroup<D> {
    const VERTEX: &'static str;
    /// Tags written for odometry and loop edges (SE(3) files tell them apart by ids).
    const EDGE_TAGS: [&'static str; 2];
    /// Numbers of a pose after the id(s): 7 for SE(3), 8 for Sim(3).
    const POSE_LEN: usize;
    fn from_numbers(v: &[f64]) -> Result<Self, String>;
    fn numbers(&self) -> Vec<f64>;
}

fn rotation(v: &[f64]) -> Result<UnitQuaternion<f64>, String> {
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    let n = q.norm();
    if !(n.is_finite() && n > 1e-6) {
        return Err(format!(
            "quaternion ({}, {}, {}, {}) has no direction",
            v[3], v[4], v[5], v[6]
        ));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

fn pose_numbers(t: &Vector3<f64>, q: &UnitQuaternion<f64>) -> Vec<f64> {
    vec![t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

impl Element<6> for SE3 {
    const VERTEX: &'static str = "VERTEX_SE3:QUAT";
    const EDGE_TAGS: [&'static str; 2] = ["EDGE_SE3:QUAT"; 2];
    const POSE_LEN: usize = 7;
    fn from_numbers(v: &[f64]) -> Result<Self, String> {
        Ok(SE3::from_parts(
            rotation(v)?,
            Vector3::new(v[0], v[1], v[2]),
        ))
    }
    fn numbers(&self) -> Vec<f64> {
        pose_numbers(&self.translation, &self.rotation)
    }
}

impl Element<7> for Sim3 {
    const VERTEX: &'static str = "VERTEX_SIM3:QUAT";
    const EDGE_TAGS: [&'static str; 2] = ["EDGE_SIM3:QUAT", "EDGE_SIM3_LOOP:QUAT"];
    const POSE_LEN: usize = 8;
    fn from_numbers(v: &[f64]) -> Result<Self, String> {
        Sim3::try_from_parts(rotation(v)?, Vector3::new(v[0], v[1], v[2]), v[7])
            .map_err(|e| format!("scale {}: {e}", v[7]))
    }
    fn numbers(&self) -> Vec<f64> {
        let mut n = pose_numbers(&self.translation, &self.rotation);
        n.push(self.scale);
        n
    }
}

/// Which family a line's tag belongs to.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Family {
    Se3,
    Sim3,
}

/// Tokens of one data line, with its line number.
struct Line<'a> {
    number: usize,
    tag: &'a str,
    fields: Vec<&'a str>,
}

fn numbers(l: &Line, from: usize, count: usize) -> Result<Vec<f64>, G2oError> {
    if l.fields.len() != from + count {
        return Err(err(
            l.number,
            format!(
                "{} needs {} fields, found {}",
                l.tag,
                from + count,
                l.fields.len()
            ),
        ));
    }
    l.fields[from..]
        .iter()
        .map(|f| {
            f.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(l.number, format!("`{f}` is not a finite number")))
        })
        .collect()
}

fn id(l: &Line, k: usize) -> Result<u64, G2oError> {
    let f = l
        .fields
        .get(k)
        .ok_or_else(|| err(l.number, format!("{} is missing an id", l.tag)))?;
    f.parse().map_err(|_| {
        err(
            l.number,
            format!("`{f}` is not a vertex id (a non-negative integer)"),
        )
    })
}

/// Parses a g2o file (see the module documentation).
///
/// # Errors
/// A malformed or unsupported line (named by its number), an edge naming an unknown vertex, a
/// duplicate vertex, mixed SE(3)/Sim(3) lines, an information matrix that is not positive
/// definite, or a file without vertices.
pub fn parse(text: &str) -> Result<G2oGraph, G2oError> {
    let mut lines = Vec::new();
    let mut family = None;
    for (k, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or("");
        let mut fields: Vec<&str> = content.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let tag = fields.remove(0);
        let this = match tag {
            "VERTEX_SE3:QUAT" | "EDGE_SE3:QUAT" => Some(Family::Se3),
            "VERTEX_SIM3:QUAT" | "EDGE_SIM3:QUAT" | "EDGE_SIM3_LOOP:QUAT" => Some(Family::Sim3),
            "FIX" => None,
            other => {
                return Err(err(
                    k + 1,
                    format!(
                        "unsupported tag `{other}`; loopd reads VERTEX_SE3:QUAT, EDGE_SE3:QUAT \
                         and FIX, and its Sim(3) extension VERTEX_SIM3:QUAT, EDGE_SIM3:QUAT, \
                         EDGE_SIM3_LOOP:QUAT"
                    ),
                ));
            }
        };
        if let Some(f) = this {
            match family {
                None => family = Some(f),
                Some(g) if g != f => {
                    return Err(err(
                        k + 1,
                        format!(
                            "`{tag}` in a {g:?} file: a file holds SE(3) or Sim(3) lines, not both"
                        ),
                    ));
                }
                _ => {}
            }
        }
        lines.push(Line {
            number: k + 1,
            tag,
            fields,
        });
    }
    match family {
        Some(Family::Sim3) => Ok(G2oGraph::Sim3(parse_graph::<Sim3, 7>(&lines)?)),
        Some(Family::Se3) => Ok(G2oGraph::Se3(parse_graph::<SE3, 6>(&lines)?)),
        None => Err(err(
            0,
            "no vertices: expected VERTEX_SE3:QUAT or VERTEX_SIM3:QUAT lines",
        )),
    }
}

fn parse_graph<G: Element<D>, const D: usize>(lines: &[Line]) -> Result<Graph<G, D>, G2oError> {
    let mut vertices: Vec<(u64, G)> = Vec::new();
    let mut seen = HashMap::new();
    let mut fixed: Option<(usize, u64)> = None;
    for l in lines {
        if l.tag == G::VERTEX {
            let v = id(l, 0)?;
            let pose =
                G::from_numbers(&numbers(l, 1, G::POSE_LEN)?).map_err(|r| err(l.number, r))?;
            if seen.insert(v, l.number).is_some() {
                return Err(err(l.number, format!("vertex {v} defined twice")));
            }
            vertices.push((v, pose));
        } else if l.tag == "FIX" {
            if l.fields.len() != 1 {
                return Err(err(
                    l.number,
                    "FIX takes one vertex id; loopd holds one node fixed",
                ));
            }
            if let Some((line, _)) = fixed {
                return Err(err(
                    l.number,
                    format!(
                        "a second FIX (the first is on line {line}); loopd holds one node fixed"
                    ),
                ));
            }
            fixed = Some((l.number, id(l, 0)?));
        }
    }
    if vertices.is_empty() {
        return Err(err(0, format!("no {} lines", G::VERTEX)));
    }
    vertices.sort_by_key(|(v, _)| *v);
    if let Some((line, g)) = fixed {
        let at = vertices
            .iter()
            .position(|(v, _)| *v == g)
            .ok_or_else(|| err(line, format!("FIX names vertex {g}, which is not defined")))?;
        let gauge = vertices.remove(at);
        vertices.insert(0, gauge);
    }
    let index: HashMap<u64, usize> = vertices
        .iter()
        .enumerate()
        .map(|(k, (v, _))| (*v, k))
        .collect();
    let node = |l: &Line, k: usize| -> Result<usize, G2oError> {
        let v = id(l, k)?;
        index.get(&v).copied().ok_or_else(|| {
            err(
                l.number,
                format!("edge names vertex {v}, which is not defined"),
            )
        })
    };
    let info_len = D * (D + 1) / 2;
    let mut edges = Vec::new();
    for l in lines.iter().filter(|l| l.tag.starts_with("EDGE_")) {
        let (i, j) = (node(l, 0)?, node(l, 1)?);
        if i == j {
            return Err(err(l.number, "edge joins a vertex to itself"));
        }
        let v = numbers(l, 2, G::POSE_LEN + info_len)?;
        let z = G::from_numbers(&v[..G::POSE_LEN]).map_err(|r| err(l.number, r))?;
        let mut information = SMatrix::<f64, D, D>::zeros();
        let mut it = v[G::POSE_LEN..].iter();
        for r in 0..D {
            for c in r..D {
                let x = *it.next().expect("counted");
                information[(r, c)] = x;
                information[(c, r)] = x;
            }
        }
        if information.cholesky().is_none() {
            return Err(err(l.number, "information matrix is not positive definite"));
        }
        let kind = match l.tag {
            "EDGE_SIM3_LOOP:QUAT" => EdgeKind::Loop,
            "EDGE_SIM3:QUAT" => EdgeKind::Odometry,
            _ => {
                let (a, b) = (vertices[i].0, vertices[j].0);
                if a.abs_diff(b) == 1 {
                    EdgeKind::Odometry
                } else {
                    EdgeKind::Loop
                }
            }
        };
        edges.push(RelativeEdge {
            i,
            j,
            i_from_j: z,
            information,
            kind,
        });
    }
    Ok(Graph {
        ids: vertices.iter().map(|(v, _)| *v).collect(),
        poses: vertices.into_iter().map(|(_, p)| p).collect(),
        edges,
    })
}

/// Writes a graph in the format [`parse`] reads, vertices by id, `FIX` on node 0 (the gauge),
/// numbers in Rust's shortest round-trip form (so `parse(write(g))` is `g` up to quaternion
/// normalisation).
pub fn write(graph: &G2oGraph) -> String {
    match graph {
        G2oGraph::Se3(g) => write_graph(g),
        G2oGraph::Sim3(g) => write_graph(g),
    }
}

fn write_graph<G: Element<D>, const D: usize>(g: &Graph<G, D>) -> String {
    let mut out = String::new();
    let mut order: Vec<usize> = (0..g.ids.len()).collect();
    order.sort_by_key(|&k| g.ids[k]);
    let join = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:?}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for k in order {
        let _ = writeln!(
            out,
            "{} {} {}",
            G::VERTEX,
            g.ids[k],
            join(&g.poses[k].numbers())
        );
    }
    for e in &g.edges {
        let tag = G::EDGE_TAGS[usize::from(e.kind == EdgeKind::Loop)];
        let mut info = Vec::with_capacity(D * (D + 1) / 2);
        for r in 0..D {
            for c in r..D {
                info.push(e.information[(r, c)]);
            }
        }
        let _ = writeln!(
            out,
            "{tag} {} {} {} {}",
            g.ids[e.i],
            g.ids[e.j],
            join(&e.i_from_j.numbers()),
            join(&info)
        );
    }
    if let Some(id) = g.ids.first() {
        let _ = writeln!(out, "FIX {id}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const SE3_TEXT: &str = "\
# two poses and a loop
VERTEX_SE3:QUAT 10 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 11 1 0 0 0 0 0.7071067811865476 0.7071067811865476
VERTEX_SE3:QUAT 13 1 1 0 0 0 1 0
EDGE_SE3:QUAT 10 11 1 0 0 0 0 0.7071067811865476 0.7071067811865476 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400
EDGE_SE3:QUAT 11 13 1 0 0 0 0 0.7071067811865476 0.7071067811865476 100 1 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400
FIX 11
";

    /// Ids, gauge, information layout and edge kinds are read as documented; writing and reading
    /// again gives the same graph.
    #[test]
    fn reads_and_round_trips_an_se3_graph() {
        let G2oGraph::Se3(g) = parse(SE3_TEXT).expect("parse") else {
            panic!("an SE(3) file");
        };
        assert_eq!(g.ids, vec![11, 10, 13]);
        assert_eq!((g.edges[0].i, g.edges[0].j), (1, 0));
        assert_eq!(g.edges[0].kind, EdgeKind::Odometry);
        assert_eq!(g.edges[1].kind, EdgeKind::Loop);
        assert_eq!(g.edges[1].information[(0, 1)], 1.0);
        assert_eq!(g.edges[1].information[(1, 0)], 1.0);
        assert_eq!(g.edges[1].information[(3, 3)], 400.0);
        let again = parse(&write(&G2oGraph::Se3(g.clone()))).expect("re-parse");
        assert_eq!(again, G2oGraph::Se3(g));
    }

    /// The Sim(3) extension keeps scale and the loop tag.
    #[test]
    fn round_trips_a_sim3_graph() {
        let pose = |x: f64, s: f64| {
            Sim3::from_parts(
                UnitQuaternion::from_euler_angles(0.1, -0.2, x),
                Vector3::new(x, 2.0, -1.0),
                s,
            )
        };
        let info = SMatrix::<f64, 7, 7>::from_fn(|r, c| if r == c { 10.0 + r as f64 } else { 0.5 });
        let edge = |i, j, kind| RelativeEdge {
            i,
            j,
            i_from_j: pose(0.3, 1.1),
            information: info,
            kind,
        };
        let g = Graph {
            ids: vec![0, 1, 2],
            poses: vec![pose(0.0, 1.0), pose(1.0, 0.9), pose(2.0, 1.3)],
            edges: vec![
                edge(0, 1, EdgeKind::Odometry),
                edge(1, 2, EdgeKind::Odometry),
                edge(0, 2, EdgeKind::Loop),
            ],
        };
        let text = write(&G2oGraph::Sim3(g.clone()));
        assert!(text.contains("EDGE_SIM3_LOOP:QUAT 0 2"));
        let G2oGraph::Sim3(back) = parse(&text).expect("parse") else {
            panic!("a Sim(3) file");
        };
        assert_eq!(back.ids, g.ids);
        assert_eq!(
            back.edges.iter().map(|e| e.kind).collect::<Vec<_>>(),
            vec![EdgeKind::Odometry, EdgeKind::Odometry, EdgeKind::Loop]
        );
        for (a, b) in back.poses.iter().zip(&g.poses) {
            assert!(
                (a.translation - b.translation).norm() < 1e-12 && (a.scale - b.scale).abs() < 1e-12
            );
            assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
        }
        assert_eq!(back.edges[2].information, info);
    }

    /// Bad input names the line and the problem.
    #[test]
    fn errors_name_the_line() {
        let cases = [
            (
                "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE2 0 1 0 0 0 1 0 1 0 1\n",
                2,
                "unsupported tag `EDGE_SE2`",
            ),
            ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0\n", 1, "needs 8 fields"),
            (
                "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n",
                2,
                "defined twice",
            ),
            (
                "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SIM3:QUAT 1 0 0 0 0 0 0 1 1\n",
                2,
                "not both",
            ),
            (
                "VERTEX_SE3:QUAT 0 0 0 nan 0 0 0 1\n",
                1,
                "not a finite number",
            ),
            ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n", 1, "no direction"),
            ("VERTEX_SIM3:QUAT 0 0 0 0 0 0 0 1 -1\n", 1, "scale -1"),
            ("FIX 3\nVERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n", 1, "not defined"),
            ("# nothing\n", 0, "no vertices"),
        ];
        for (text, line, what) in cases {
            let e = parse(text).expect_err(text);
            assert_eq!(e.line, line, "{e}");
            assert!(e.reason.contains(what), "{e}");
        }
        let zero_info = format!(
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 1\nEDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1 {}\n",
            ["0"; 21].join(" ")
        );
        assert!(
            parse(&zero_info)
                .unwrap_err()
                .reason
                .contains("positive definite")
        );
        let dangling = SE3_TEXT.replace("EDGE_SE3:QUAT 11 13", "EDGE_SE3:QUAT 11 14");
        assert!(parse(&dangling).unwrap_err().reason.contains("vertex 14"));
    }
}
