//! Pose-graph optimisation over Sim(3) (monocular maps, the server's graphs) or SE(3) (metric
//! front ends, the standard g2o benchmarks; see [`crate::g2o`]).
//!
//! Nodes are keyframe poses `world_from_kf`; edges are relative measurements `z = i_from_j` with
//! a D×D information matrix Ω in the group's tangent order (`[ρ, ω, σ]` for Sim(3), `[ρ, ω]` for
//! SE(3)). The
//! residual of an edge is `r = Log(z⁻¹·T_i⁻¹·T_j)` (see [`crate::relative_residual`]); the cost is
//! `Σ_odometry rᵀΩr + Σ_loops ρ(rᵀΩr)` with a robust kernel ρ on loop edges only.
//!
//! The solver is Levenberg–Marquardt on right perturbations `T ← T·Exp(δ)` with a sparse
//! Cholesky factorisation (faer) of the normal equations; node 0 is held fixed (gauge). Edge
//! Jacobians are closed-form (`∂r/∂δ_j = J_r⁻¹(r)`, `∂r/∂δ_i = −J_r⁻¹(r)·Ad(T_j⁻¹·T_i)`, with the
//! Sim(3) `J_r⁻¹` as a Bernoulli series of `ad(r)` for small residuals); the block pattern, a
//! fill-reducing node ordering and the symbolic factorisation are computed once per call and
//! reused by every LM iteration of every annealing stage. Loop
//! edges are kept with their measured Sim(3) on every run (unlike DPV-SLAM, which resets old
//! loops to the current estimate).
//!
//! Robustness against false loops (see [`robust`]): the Cauchy kernel is annealed from a scale
//! that covers the largest initial loop χ² down to its final scale (graduated non-convexity, so
//! a true loop with a large initial error is not switched off early); after convergence every loop
//! whose χ² exceeds a gate is rejected and the graph is solved once more without it. The report
//! lists each loop's final weight, χ² and status.

pub mod consistency;
pub mod pcm;
pub mod robust;
mod solver;

use nalgebra::SMatrix;

use crate::error::GeometryError;
use crate::lie::LieGroup;
use crate::se3::SE3;
use crate::sim3::{Matrix7, Sim3};

pub use robust::{LoopStatus, RobustKernel};

/// Role of an edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EdgeKind {
    /// Consecutive keyframes from odometry: never down-weighted.
    Odometry,
    /// A loop closure: robust kernel and rejection gate apply.
    Loop,
}

/// A relative measurement between nodes `i` and `j` in the group `G` of dimension `D`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativeEdge<G, const D: usize> {
    /// Index of node i.
    pub i: usize,
    /// Index of node j.
    pub j: usize,
    /// Measured `i_from_j`.
    pub i_from_j: G,
    /// Information matrix (inverse covariance) of the residual, symmetric positive definite.
    pub information: SMatrix<f64, D, D>,
    /// Odometry or loop.
    pub kind: EdgeKind,
}

/// A relative Sim(3) measurement (the server's graphs).
pub type Edge = RelativeEdge<Sim3, 7>;

/// A relative SE(3) measurement (metric graphs, g2o's `EDGE_SE3:QUAT`).
pub type Se3Edge = RelativeEdge<SE3, 6>;

/// Optimiser settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseGraphParams {
    /// Maximum LM iterations per solve.
    pub max_iterations: usize,
    /// Initial LM damping λ (Marquardt: `H_kk += λ·H_kk`).
    pub initial_lambda: f64,
    /// Stop when the relative cost decrease of an accepted step is below this.
    pub relative_tolerance: f64,
    /// Kernel on loop edges (`None`: plain least squares).
    pub kernel: Option<RobustKernel>,
    /// χ² gate for loop rejection after convergence (`None`: no rejection). The 99.9 % quantile
    /// of χ²(7) is 24.32.
    pub rejection_chi2: Option<f64>,
    /// Gate on a loop's innovation against the odometry chain between its nodes, before the
    /// optimisation ([`consistency`]; `None`: no test). Loops above it are rejected.
    pub odometry_gate_chi2: Option<f64>,
    /// Gate on the cycle χ² of two loops ([`pcm`]; `None`: no test): a χ² value, or
    /// [`pcm::FAMILY_GATE`] for the gate that a true loop passes against all the others with
    /// probability 0.999. Loops outside the largest set of pairwise-consistent loops are rejected
    /// before the optimisation.
    pub pairwise_gate_chi2: Option<f64>,
}

/// The server's settings: Cauchy kernel (scale 5) on loops, the χ² gate at 24.32, at most 50
/// LM iterations per solve, initial damping λ₀ = 1e-8 (as [`PoseGraphParams::least_squares`]:
/// with 1e-4 the damped steps of the final re-weighting converge linearly, ~10 iterations per
/// re-weighting round instead of ~3; `benches/pgo.rs`: 1 000 nodes 194 → 53 iterations with the
/// one-iteration annealing stages, same optimum to 1e-7 m).
impl Default for PoseGraphParams {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            initial_lambda: 1e-8,
            relative_tolerance: 1e-10,
            kernel: Some(RobustKernel::Cauchy { scale: 5.0 }),
            rejection_chi2: Some(24.32),
            odometry_gate_chi2: None,
            pairwise_gate_chi2: None,
        }
    }
}

impl PoseGraphParams {
    /// Plain least squares as GTSAM's and g2o's Levenberg–Marquardt run it on the standard
    /// benchmarks: no kernel and no gates, at most 100 iterations (GTSAM's cap), initial
    /// damping λ = 1e-8. Marquardt's `(1 + λ)·H_kk` damping slows ill-conditioned graphs even at
    /// small λ: on parking-garage λ₀ = 1e-4 needs 16 iterations, 1e-8 needs 8, 1e-14 (Gauss–Newton)
    /// 5; on torus3D, whose large first steps need damping, 1e-8 is as good as any
    /// (`benches/g2o.rs`, docs/bench/pgo-g2o.md).
    pub fn least_squares() -> Self {
        Self {
            max_iterations: 100,
            initial_lambda: 1e-8,
            kernel: None,
            rejection_chi2: None,
            odometry_gate_chi2: None,
            ..Self::default()
        }
    }

    /// [`PoseGraphParams::least_squares`] with the loop treatment `r` for D-dimensional residuals.
    pub fn with_robustness(r: Robustness, dim: usize) -> Self {
        let gate = chi2_999(dim);
        let tls = Some(RobustKernel::TruncatedLeastSquares { scale: gate.sqrt() });
        let (kernel, rejection_chi2, odometry_gate_chi2) = match r {
            Robustness::None => (None, None, None),
            Robustness::Cauchy => (Self::default().kernel, Some(gate), Some(gate)),
            Robustness::Gnc => (tls, None, None),
            Robustness::GatedGnc => (tls, None, Some(gate)),
            Robustness::PcmGnc => (tls, None, None),
        };
        Self {
            kernel,
            rejection_chi2,
            odometry_gate_chi2,
            pairwise_gate_chi2: (r == Robustness::PcmGnc).then_some(pcm::FAMILY_GATE),
            ..Self::least_squares()
        }
    }
}

/// How loop edges are made robust against false loops, as `loopd graph optimize --robust` names
/// it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Robustness {
    /// Plain least squares ([`PoseGraphParams::least_squares`]).
    None,
    /// The server's treatment: loops inconsistent with the odometry chain between their nodes
    /// refused first ([`consistency`], gate [`chi2_999`]), then the annealed Cauchy kernel of
    /// [`PoseGraphParams::default`] and the χ² gate [`chi2_999`] that rejects loops.
    Cauchy,
    /// Graduated non-convexity on truncated least squares with threshold `√chi2_999(D)`
    /// ([`RobustKernel::TruncatedLeastSquares`]).
    Gnc,
    /// The odometry consistency gate of `Cauchy`, then GNC on the loops it lets through.
    GatedGnc,
    /// The largest pairwise-consistent set of loops ([`pcm`], [`pcm::FAMILY_GATE`]), then GNC on
    /// it.
    PcmGnc,
}

/// The 99.9 % quantile of χ²(D) for a D-dimensional residual: 22.458 (SE(3), D = 6) and 24.322
/// (Sim(3), D = 7).
pub fn chi2_999(dim: usize) -> f64 {
    if dim == 6 { 22.458 } else { 24.322 }
}

/// Outcome of one loop edge.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopReport {
    /// Index of the edge in the input.
    pub edge: usize,
    /// Final χ² = rᵀΩr.
    pub chi2: f64,
    /// Final robust weight ρ'(χ²) (0 for rejected loops).
    pub weight: f64,
    /// Accepted, down-weighted or rejected.
    pub status: LoopStatus,
    /// The loop's innovation χ² against the odometry chain between its nodes, before the
    /// optimisation, when `odometry_gate_chi2` is set and the nodes are joined by such a chain
    /// ([`consistency`]). Above the gate, it is what rejected the loop.
    pub innovation_chi2: Option<f64>,
}

/// Optimisation result.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseGraphResult<G = Sim3> {
    /// Optimised `world_from_kf` poses (node 0 unchanged).
    pub poses: Vec<G>,
    /// Total LM iterations over all solves.
    pub iterations: usize,
    /// Robust cost `Σ ρ(rᵀΩr)` of the initial poses (without GTSAM's and g2o's ½).
    pub initial_cost: f64,
    /// Robust cost at the end (rejected loops excluded).
    pub final_cost: f64,
    /// One entry per loop edge, in input order.
    pub loops: Vec<LoopReport>,
}

/// Optimises the pose graph (Sim(3) or SE(3)). `poses` are the initial `world_from_kf`; node 0
/// stays fixed.
///
/// # Errors
/// Edges that name a missing node or a self-loop, information matrices that are not SPD,
/// non-finite input, or a failed factorisation.
pub fn optimize<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    params: &PoseGraphParams,
) -> Result<PoseGraphResult<G>, GeometryError> {
    optimize_from(poses, edges, params, &[])
}

/// [`optimize`] warm-started at a previous solution: `poses` are that solution (with any new
/// nodes chained on), and `settled_outliers` the edge indices of the loops the previous solve
/// rejected. Those loops stay in the graph and are judged again, but their χ² — large by
/// construction — no longer sets the scale the Cauchy annealing starts from, so an update after
/// one new loop anneals only as far as that loop needs, instead of replaying the whole schedule
/// from the false loops' χ² (`benches/pgo.rs`, `update_s`).
///
/// # Errors
/// As [`optimize`].
pub fn optimize_from<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    params: &PoseGraphParams,
    settled_outliers: &[usize],
) -> Result<PoseGraphResult<G>, GeometryError> {
    validate(poses, edges)?;
    robust::optimize_robust_with(
        poses,
        edges,
        params,
        G::right_jacobian_inverse,
        &robust::SCHEDULE,
        settled_outliers,
    )
}

/// `½ Σ rᵀΩr` over all edges at `poses`: the error GTSAM's `NonlinearFactorGraph::error` and g2o
/// report (plain least squares, no kernel), for comparisons with them.
pub fn half_chi2<G: LieGroup<D>, const D: usize>(poses: &[G], edges: &[RelativeEdge<G, D>]) -> f64 {
    0.5 * solver::chi2_all(poses, edges).iter().sum::<f64>()
}

/// Marginal covariances of `nodes` at `poses` (typically an optimum from [`optimize`]): the
/// Gauss–Newton approximation `Σ_k = (H⁻¹)_kk` of the 7×7 covariance of the right perturbation
/// `δ_k` in `T_k = T̂_k·Exp(δ_k)`, tangent order `[ρ, ω, σ]`, with node 0 held fixed (its
/// covariance is zero: uncertainty is relative to the first keyframe). Every edge counts with
/// its full information: leave out the loops the optimiser rejected, or scale their information
/// by the reported weight.
///
/// # Errors
/// As [`optimize`].
pub fn marginal_covariances(
    poses: &[Sim3],
    edges: &[Edge],
    nodes: &[usize],
) -> Result<Vec<Matrix7>, GeometryError> {
    validate(poses, edges)?;
    if let Some(&k) = nodes.iter().find(|&&k| k >= poses.len()) {
        return Err(GeometryError::InvalidParameter {
            name: "nodes",
            reason: format!("node {k} of a graph with {} nodes", poses.len()),
        });
    }
    let mut pat = solver::Pattern::new(7, poses.len(), &pairs(edges))?;
    let weights = vec![1.0; edges.len()];
    solver::marginal_covariances(
        &mut pat,
        poses,
        edges,
        &weights,
        nodes,
        <Sim3 as crate::lie::LieGroup<7>>::right_jacobian_inverse,
    )
}

/// The optimiser as it was before the closed-form Jacobians and the shortened annealing: `J_r⁻¹`
/// by inverting the quadrature `J_r` and a full LM solve at every annealing scale. Same poses as
/// [`optimize`] to ~1e-6 m (7e-8 m at 1k nodes, 1.4e-6 m at 10k in `benches/pgo.rs`), 6–8×
/// slower; kept as the reference that tests and `benches/pgo.rs --reference` compare with.
///
/// # Errors
/// As [`optimize`].
#[doc(hidden)]
pub fn optimize_reference(
    poses: &[Sim3],
    edges: &[Edge],
    params: &PoseGraphParams,
) -> Result<PoseGraphResult, GeometryError> {
    validate(poses, edges)?;
    robust::optimize_robust_with(
        poses,
        edges,
        params,
        jr_inverse_quadrature,
        &robust::REFERENCE_SCHEDULE,
        &[],
    )
}

/// The reference evaluation of `J_r⁻¹`: inverse of the 16-point quadrature `J_r`.
fn jr_inverse_quadrature(r: &crate::sim3::Vector7) -> Option<Matrix7> {
    <Sim3 as crate::lie::LieGroup<7>>::right_jacobian(r).try_inverse()
}

/// The node pairs `(i, j)` of the edges, which is all the sparsity pattern needs.
pub(crate) fn pairs<G, const D: usize>(edges: &[RelativeEdge<G, D>]) -> Vec<(usize, usize)> {
    edges.iter().map(|e| (e.i, e.j)).collect()
}

fn validate<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
) -> Result<(), GeometryError> {
    for p in poses {
        let m = p.to_matrix();
        // The linear part is s·R: a positive determinant s³ (Sim(3)) or 1 (SE(3)).
        let det = m.fixed_view::<3, 3>(0, 0).determinant();
        if !(det.is_finite() && det > 0.0) {
            return Err(GeometryError::InvalidScale(det.cbrt()));
        }
        if !m.iter().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite("pose translation"));
        }
    }
    let n = poses.len();
    for (k, e) in edges.iter().enumerate() {
        for node in [e.i, e.j] {
            if node >= n {
                return Err(GeometryError::UnknownNode {
                    edge: k,
                    node,
                    nodes: n,
                });
            }
        }
        if e.i == e.j {
            return Err(GeometryError::InvalidParameter {
                name: "edge",
                reason: format!("edge {k} connects node {} to itself", e.i),
            });
        }
        let om: SMatrix<f64, D, D> = e.information;
        if (om - om.transpose()).norm() > 1e-9 * om.norm() || om.cholesky().is_none() {
            return Err(GeometryError::BadInformation(k));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::robust::{REFERENCE_SCHEDULE, SCHEDULE, optimize_robust_with};
    use super::*;
    use crate::lie::LieGroup;
    use crate::sim3::Vector7;
    use crate::synthetic::{Scenario, generate, max_difference};

    fn problem() -> crate::synthetic::Problem {
        generate(&Scenario {
            nodes: 600,
            laps: 2,
            loop_every: 10,
            false_loops: 6,
            seed: 11,
            ..Scenario::default()
        })
    }

    /// On a chain 0 → 1 → 2 at zero residual the covariances are known in closed form: the
    /// perturbation of node 2 is `δ_2 = Ad(T_12⁻¹)·δ_1 + n_12`, so `Σ_1 = Ω_01⁻¹` and
    /// `Σ_2 = A·Σ_1·Aᵀ + Ω_12⁻¹` with `A = Ad(T_12⁻¹)`; node 0 (the gauge) has none.
    #[test]
    fn marginal_covariances_of_a_chain_match_the_closed_form() {
        let t01 = Sim3::exp(&Vector7::from_column_slice(&[
            0.5, -0.2, 1.0, 0.1, 0.3, -0.2, 0.05,
        ]));
        let t12 = Sim3::exp(&Vector7::from_column_slice(&[
            -0.3, 0.8, 0.2, -0.4, 0.1, 0.2, -0.1,
        ]));
        let poses = [Sim3::identity(), t01, t01.compose(&t12)];
        let om_a = Matrix7::from_fn(|r, c| if r == c { 100.0 + 10.0 * r as f64 } else { 1.0 });
        let om_b = Matrix7::from_fn(|r, c| {
            if r == c {
                400.0 - 20.0 * c as f64
            } else {
                -2.0
            }
        });
        let edge = |i, j, z, information| Edge {
            i,
            j,
            i_from_j: z,
            information,
            kind: EdgeKind::Odometry,
        };
        let edges = [edge(0, 1, t01, om_a), edge(1, 2, t12, om_b)];
        let cov = marginal_covariances(&poses, &edges, &[0, 1, 2]).expect("covariances");
        let s1 = om_a.try_inverse().unwrap();
        let a = t12.inverse().adjoint();
        let s2 = a * s1 * a.transpose() + om_b.try_inverse().unwrap();
        assert_eq!(cov[0], Matrix7::zeros());
        assert!((cov[1] - s1).norm() < 1e-9 * s1.norm(), "{}", cov[1] - s1);
        assert!((cov[2] - s2).norm() < 1e-9 * s2.norm(), "{}", cov[2] - s2);
        assert!(marginal_covariances(&poses, &edges, &[3]).is_err());
    }

    /// Closed-form Jacobians give the same optimum as the quadrature ones, on a drifted graph
    /// with false loops (same schedule).
    #[test]
    fn closed_form_jacobians_reproduce_quadrature_solution() {
        let p = problem();
        let params = PoseGraphParams::default();
        let reference = optimize_robust_with(
            &p.initial,
            &p.edges,
            &params,
            jr_inverse_quadrature,
            &REFERENCE_SCHEDULE,
            &[],
        )
        .expect("reference");
        let fast = optimize_robust_with(
            &p.initial,
            &p.edges,
            &params,
            <Sim3 as LieGroup<7>>::right_jacobian_inverse,
            &REFERENCE_SCHEDULE,
            &[],
        )
        .expect("closed form");
        let d = max_difference(&fast.poses, &reference.poses);
        let ds = fast
            .poses
            .iter()
            .zip(&reference.poses)
            .map(|(a, b)| (a.scale / b.scale).ln().abs())
            .fold(0.0, f64::max);
        println!("closed form vs quadrature: max |Δt| {d:e} m, max |Δσ| {ds:e}");
        assert!(d < 1e-6 && ds < 1e-6, "Δt {d:e}, Δσ {ds:e}");
        let statuses = |r: &PoseGraphResult| r.loops.iter().map(|l| l.status).collect::<Vec<_>>();
        assert_eq!(statuses(&fast), statuses(&reference));
    }

    /// An update warm-started at the previous solution, with the loops it rejected passed as
    /// settled, lands on the cold solve of the whole graph (same poses to 1e-6 m, same loop
    /// decisions) in a fraction of its iterations.
    #[test]
    fn warm_update_with_settled_outliers_reproduces_the_cold_solve() {
        let p = problem();
        let params = PoseGraphParams::default();
        let cold = optimize(&p.initial, &p.edges, &params).expect("cold");
        let (newest, without) = crate::synthetic::hold_out_newest_loop(&p);
        let before = optimize(&p.initial, &without, &params).expect("before");
        let settled = crate::synthetic::rejected_with_held_out(&before, newest);
        assert!(!settled.is_empty(), "the false loops were rejected");
        let warm = optimize_from(&before.poses, &p.edges, &params, &settled).expect("warm");
        let d = max_difference(&warm.poses, &cold.poses);
        println!(
            "warm {} vs cold {} iterations, {d:e} m",
            warm.iterations, cold.iterations
        );
        assert!(d < 1e-6, "Δt {d:e}");
        let statuses = |r: &PoseGraphResult| r.loops.iter().map(|l| l.status).collect::<Vec<_>>();
        assert_eq!(statuses(&warm), statuses(&cold));
        assert!(3 * warm.iterations < cold.iterations);
    }

    /// `optimize` (closed form, shortened annealing) lands on the reference optimum with the
    /// same loop decisions and far fewer LM iterations.
    #[test]
    fn optimize_reproduces_reference_solution() {
        let p = problem();
        let params = PoseGraphParams::default();
        let reference = optimize_reference(&p.initial, &p.edges, &params).expect("reference");
        let fast = optimize(&p.initial, &p.edges, &params).expect("fast");
        let d = max_difference(&fast.poses, &reference.poses);
        println!(
            "{SCHEDULE:?}: max |Δt| {d:e} m; iterations {} vs {}",
            fast.iterations, reference.iterations
        );
        assert!(d < 1e-6, "Δt {d:e}");
        let statuses = |r: &PoseGraphResult| r.loops.iter().map(|l| l.status).collect::<Vec<_>>();
        assert_eq!(statuses(&fast), statuses(&reference));
        assert!(2 * fast.iterations < reference.iterations);
        assert!((fast.final_cost - reference.final_cost).abs() <= 1e-6 * reference.final_cost);
    }
}
