//! Synthetic Sim(3) pose graphs for tests and benchmarks (deterministic, seeded).
//!
//! The ground truth is a camera moving `laps` times around a circle of radius `radius` (metres)
//! with a vertical wobble, `world_from_kf[k]`. Odometry measurements are the true relative poses
//! times a constant per-step bias `Exp(drift)` (systematic drift in translation, rotation and
//! scale, as monocular odometry has) times Gaussian noise `Exp(n)`, `n ~ N(0, diag(σ²))`. The
//! initial guess chains the odometry. Loop edges join keyframes at the same place on different
//! laps (true relative pose with noise); false loops join random distant keyframes with a
//! measurement claiming they are ~1 m apart.

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use nalgebra::SVector;

use crate::lie::LieGroup;
use crate::pose_graph::{Edge, EdgeKind, RelativeEdge};
use crate::sim3::{Matrix7, Sim3, Vector7};

/// Scenario parameters.
#[derive(Clone, Copy, Debug)]
pub struct Scenario {
    /// Number of keyframes.
    pub nodes: usize,
    /// Laps around the circle.
    pub laps: usize,
    /// Circle radius (m).
    pub radius: f64,
    /// Per-step bias `[ρ, ω, σ]`.
    pub drift: [f64; 7],
    /// Standard deviations `[ρ, ω, σ]` of the random noise per step (and of loop measurements).
    pub sigma: [f64; 7],
    /// Standard deviations the information matrices assume (`Ω = diag(1/σ²)`): the total
    /// per-step error budget of the odometry, bias included, as a tuned front end reports it.
    pub info_sigma: [f64; 7],
    /// A true loop edge every this many keyframes on laps ≥ 2 (with `laps = 1`: only the closing
    /// edge last → first).
    pub loop_every: usize,
    /// Number of false loop edges.
    pub false_loops: usize,
    /// RNG seed.
    pub seed: u64,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            nodes: 1000,
            laps: 1,
            radius: 20.0,
            drift: [2e-4, -1e-4, 1e-4, 1e-5, -1e-5, 4e-4, 2e-4],
            sigma: [1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5, 1e-5],
            info_sigma: [5e-4, 5e-4, 5e-4, 5e-4, 5e-4, 5e-4, 5e-4],
            loop_every: 10,
            false_loops: 0,
            seed: 1,
        }
    }
}

/// A generated problem.
#[derive(Clone, Debug)]
pub struct Problem {
    /// Ground-truth `world_from_kf`.
    pub truth: Vec<Sim3>,
    /// Initial guess (chained odometry).
    pub initial: Vec<Sim3>,
    /// Odometry and loop edges.
    pub edges: Vec<Edge>,
    /// Indices (into `edges`) of the injected false loops.
    pub false_loop_edges: Vec<usize>,
}

fn noise(rng: &mut ChaCha8Rng, sigma: &[f64; 7]) -> Vector7 {
    Vector7::from_fn(|k, _| {
        // Box–Muller.
        let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        let z = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
        z * sigma[k]
    })
}

fn truth_pose(k: usize, n: usize, laps: usize, radius: f64) -> Sim3 {
    let a = 2.0 * std::f64::consts::PI * laps as f64 * k as f64 / n as f64;
    let p = Vector3::new(radius * a.cos(), radius * a.sin(), 0.5 * (3.0 * a).sin());
    // Camera looks along the direction of travel (z forward), y down.
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a + std::f64::consts::FRAC_PI_2);
    let cam = UnitQuaternion::from_euler_angles(
        -std::f64::consts::FRAC_PI_2,
        0.0,
        -std::f64::consts::FRAC_PI_2,
    );
    Sim3::from_parts(yaw * cam, p, 1.0)
}

/// Information matrix `diag(1/σ²)`.
pub fn information(sigma: &[f64; 7]) -> Matrix7 {
    Matrix7::from_diagonal(&Vector7::from_fn(|k, _| 1.0 / (sigma[k] * sigma[k])))
}

/// Generates the problem.
pub fn generate(s: &Scenario) -> Problem {
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let n = s.nodes;
    let truth: Vec<Sim3> = (0..n).map(|k| truth_pose(k, n, s.laps, s.radius)).collect();
    let info = information(&s.info_sigma);
    let bias = Sim3::exp(&Vector7::from_column_slice(&s.drift));
    let mut edges = Vec::new();
    let mut initial = vec![truth[0]];
    for k in 1..n {
        let rel = truth[k - 1].inverse().compose(&truth[k]);
        let z = rel
            .compose(&bias)
            .compose(&Sim3::exp(&noise(&mut rng, &s.sigma)));
        initial.push(initial[k - 1].compose(&z));
        edges.push(Edge {
            i: k - 1,
            j: k,
            i_from_j: z,
            information: info,
            kind: EdgeKind::Odometry,
        });
    }
    let add_loop = |i: usize, j: usize, rng: &mut ChaCha8Rng, edges: &mut Vec<Edge>| {
        let rel = truth[i].inverse().compose(&truth[j]);
        let z = rel.compose(&Sim3::exp(&noise(rng, &s.sigma)));
        edges.push(Edge {
            i,
            j,
            i_from_j: z,
            information: info,
            kind: EdgeKind::Loop,
        });
    };
    if s.laps <= 1 {
        add_loop(n - 1, 0, &mut rng, &mut edges);
    } else {
        let per_lap = n / s.laps;
        for i in (per_lap..n).step_by(s.loop_every.max(1)) {
            add_loop(i, i - per_lap, &mut rng, &mut edges);
        }
    }
    let mut false_loop_edges = Vec::new();
    for _ in 0..s.false_loops {
        let (i, j) = loop {
            let i = rng.random_range(0..n);
            let j = rng.random_range(0..n);
            if i.abs_diff(j) > n / 10 {
                break (i, j);
            }
        };
        let claim = Vector7::from_fn(|k, _| {
            let u: f64 = rng.random_range(-1.0..1.0);
            u * [1.0, 1.0, 1.0, 0.2, 0.2, 0.2, 0.1][k]
        });
        false_loop_edges.push(edges.len());
        edges.push(Edge {
            i,
            j,
            i_from_j: Sim3::exp(&claim),
            information: info,
            kind: EdgeKind::Loop,
        });
    }
    Problem {
        truth,
        initial,
        edges,
        false_loop_edges,
    }
}

/// Position errors `‖t_est − t_true‖` (m): RMSE and maximum.
pub fn position_error(est: &[Sim3], truth: &[Sim3]) -> (f64, f64) {
    let errs: Vec<f64> = est
        .iter()
        .zip(truth)
        .map(|(a, b)| (a.translation - b.translation).norm())
        .collect();
    let rmse = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
    (rmse, errs.iter().cloned().fold(0.0, f64::max))
}

/// Maximum position difference between two solutions (m), in either group: `‖t_a − t_b‖` of the
/// homogeneous matrices' translation columns.
pub fn max_difference<G: LieGroup<D>, const D: usize>(a: &[G], b: &[G]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = x.to_matrix().fixed_view::<3, 1>(0, 3) - y.to_matrix().fixed_view::<3, 1>(0, 3);
            d.norm()
        })
        .fold(0.0, f64::max)
}

/// Half the largest side of the axis-aligned bounding box of the poses' positions (m): the
/// extent [`corrupt_loops`] spreads false measurements over.
pub fn half_extent<G: LieGroup<D>, const D: usize>(poses: &[G]) -> f64 {
    (0..3)
        .map(|r| {
            let v = poses.iter().map(|p| p.to_matrix()[(r, 3)]);
            0.5 * (v.clone().fold(f64::NEG_INFINITY, f64::max) - v.fold(f64::INFINITY, f64::min))
        })
        .fold(0.0, f64::max)
}

/// The edges without those at the ascending indices `removed` (e.g. the false loops of
/// [`corrupt_loops`]: the graph whose solution is the outlier-free one).
pub fn without_edges<G: Copy, const D: usize>(
    edges: &[RelativeEdge<G, D>],
    removed: &[usize],
) -> Vec<RelativeEdge<G, D>> {
    (0..edges.len())
        .filter(|k| removed.binary_search(k).is_err())
        .map(|k| edges[k])
        .collect()
}

/// Replaces `fraction` of the loop edges (kind [`EdgeKind::Loop`]) by false loops, as the GNC
/// and PCM evaluations corrupt the standard benchmarks: each chosen edge keeps its information
/// matrix but joins two random nodes at least two apart with a random measurement `Exp(ξ)` — the
/// translation part of ξ uniform in the cube `[−extent, extent]³`, rotation vector with a uniform direction and an angle
/// uniform in `[0, π)`, and for Sim(3) a log-scale uniform in `[−0.3, 0.3]`. Returns the indices of
/// the replaced edges, ascending. Deterministic in `seed`.
pub fn corrupt_loops<G: LieGroup<D>, const D: usize>(
    edges: &mut [RelativeEdge<G, D>],
    n_nodes: usize,
    fraction: f64,
    extent: f64,
    seed: u64,
) -> Vec<usize> {
    if n_nodes < 3 {
        return Vec::new();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut loops: Vec<usize> = (0..edges.len())
        .filter(|&k| edges[k].kind == EdgeKind::Loop)
        .collect();
    let count = ((loops.len() as f64) * fraction).round() as usize;
    // Partial Fisher–Yates: the first `count` of a random permutation.
    for k in 0..count.min(loops.len()) {
        let pick = rng.random_range(k..loops.len());
        loops.swap(k, pick);
    }
    let mut chosen: Vec<usize> = loops.into_iter().take(count).collect();
    chosen.sort_unstable();
    for &k in &chosen {
        let (i, j) = loop {
            let i = rng.random_range(0..n_nodes);
            let j = rng.random_range(0..n_nodes);
            if i.abs_diff(j) >= 2 {
                break (i, j);
            }
        };
        let axis = loop {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let n: f64 = v.norm();
            if n > 1e-3 && n <= 1.0 {
                break v / n;
            }
        };
        let angle = rng.random_range(0.0..std::f64::consts::PI);
        let mut xi = SVector::<f64, D>::zeros();
        for r in 0..3 {
            xi[r] = rng.random_range(-extent..extent);
            xi[3 + r] = axis[r] * angle;
        }
        if D == 7 {
            xi[6] = rng.random_range(-0.3..0.3);
        }
        let e = &mut edges[k];
        e.i = i;
        e.j = j;
        e.i_from_j = G::exp(&xi);
    }
    chosen
}

/// The warm-update case of a map server: the index of the problem's newest true loop (the one
/// with the largest node) and the problem's edges without it.
pub fn hold_out_newest_loop(p: &Problem) -> (usize, Vec<Edge>) {
    let newest = (0..p.edges.len())
        .filter(|&k| p.edges[k].kind == EdgeKind::Loop && !p.false_loop_edges.contains(&k))
        .max_by_key(|&k| p.edges[k].i.max(p.edges[k].j))
        .expect("a true loop");
    let mut without = p.edges.clone();
    without.remove(newest);
    (newest, without)
}

/// The loops `before` (a solve without edge `held_out`) rejected, as indices into the edge list
/// with `held_out` back in place: the `settled_outliers` of `pose_graph::optimize_from`.
pub fn rejected_with_held_out(before: &crate::PoseGraphResult, held_out: usize) -> Vec<usize> {
    before
        .loops
        .iter()
        .filter(|l| l.status == crate::LoopStatus::Rejected)
        .map(|l| {
            if l.edge >= held_out {
                l.edge + 1
            } else {
                l.edge
            }
        })
        .collect()
}
