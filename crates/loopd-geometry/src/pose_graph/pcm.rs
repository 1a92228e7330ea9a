//! Pairwise consistency of loops (PCM: Mangelson, Dominic, Eustice & Vasudevan, ICRA 2018): keep
//! the largest set of loops that agree with each other, before the optimisation.
//!
//! Two loops `l: i_l ← j_l` and `m: i_m ← j_m` whose ends lie on the same odometry runs close a
//! cycle: `E = Z_l · C(j_l, j_m) · Z_m⁻¹ · C(i_m, i_l)`, with `Z` the measured `i_from_j` and
//! `C(a, b) = T_a⁻¹·T_b` the odometry chain from `a` to `b` (the composed odometry
//! measurements). For two true loops `E ≈ I`. With right perturbations `A_k ← A_k·Exp(η_k)` of the
//! four factors, `E ← E·Exp(ξ)`, `ξ = Σ_k Ad((A_{k+1}⋯A_4)⁻¹)·η_k`, so
//!
//! `Σ_E = Σ_k Ad((A_{k+1}⋯A_4)⁻¹)·cov(η_k)·Ad((A_{k+1}⋯A_4)⁻¹)ᵀ`
//!
//! with `cov(η) = Ω⁻¹` for `Z_l`, `Ad(Z_m)·Ω_m⁻¹·Ad(Z_m)ᵀ` for `Z_m⁻¹`, and the chain covariances
//! of [`super::consistency`] (prefix sums, `O(1)` per pair) for the two chain segments. The loops
//! are consistent when `Log(E)ᵀΣ_E⁻¹Log(E)` is below the gate. (The two segments are treated as
//! independent; when they overlap on one run this overstates `Σ_E`, i.e. errs towards
//! consistency.)
//!
//! The loops kept are a maximum clique of the consistency graph, found by the greedy heuristic
//! of parallel maximum-clique solvers (Rossi et al., PMC): from each loop in order of degree,
//! grow a clique by adding the candidate of highest degree among those adjacent to the whole
//! clique; keep the largest. A true loop is tested tightly against the true loops near it (short
//! chains), so a false loop consistent with far loops only (long, wide chains) is still left out.

use nalgebra::SMatrix;
use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::consistency::ChainPrefix;
use super::{EdgeKind, RelativeEdge};
use crate::lie::LieGroup;

/// `pairwise_gate_chi2` value that asks [`consistent_loops`] for the family-wise gate: with L
/// candidate loops, each loop is tested against L − 1 others, so a per-pair gate at the 99.9 %
/// quantile would leave out a true loop by chance in a fraction `1 − 0.999^(L−1)` of cases (16 %
/// for L = 174); the gate is the χ²(D) quantile at `1 − 0.001/(L − 1)` instead (Bonferroni), so that
/// a true loop fails any of its tests with probability ≤ 0.001 (34.1 for D = 6 and L = 174).
pub const FAMILY_GATE: f64 = -1.0;

/// The family-wise gate (see [`FAMILY_GATE`]) for `loops` candidate loops with D-dimensional
/// residuals.
pub fn family_gate(dim: usize, loops: usize) -> f64 {
    let alpha = 0.001 / (loops.max(2) - 1) as f64;
    ChiSquared::new(dim as f64)
        .map(|c| c.inverse_cdf(1.0 - alpha))
        .unwrap_or(f64::INFINITY)
}

/// The cycle χ² of loops `l` and `m` with measurement covariances `s_l = Ω_l⁻¹`, `s_m = Ω_m⁻¹`
/// (see the module docs), `None` when their ends do not lie on shared runs in either orientation
/// of `m`, or a covariance is singular.
fn pair_chi2<G: LieGroup<D>, const D: usize>(
    prefix: &ChainPrefix<D>,
    poses: &[G],
    (l, s1): (&RelativeEdge<G, D>, &SMatrix<f64, D, D>),
    (m, s_m): (&RelativeEdge<G, D>, &SMatrix<f64, D, D>),
) -> Option<f64> {
    // The third factor `A_3` goes from `m`'s end on `l.j`'s run to its end on `l.i`'s run: `Z_m⁻¹`
    // (right-perturbation covariance `Ad(Z_m)·Ω_m⁻¹·Ad(Z_m)ᵀ`), or `Z_m` itself when `m` is
    // written the other way round.
    let (mi, mj, a3, s3) = if prefix.same_run(l.j, m.j) && prefix.same_run(l.i, m.i) {
        let ad = m.i_from_j.adjoint();
        (m.i, m.j, m.i_from_j.inverse(), ad * s_m * ad.transpose())
    } else if prefix.same_run(l.j, m.i) && prefix.same_run(l.i, m.j) {
        (m.j, m.i, m.i_from_j, *s_m)
    } else {
        return None;
    };
    let (c2, s2) = prefix.chain(poses, l.j, mj)?;
    let (c4, s4) = prefix.chain(poses, mi, l.i)?;
    let e = l.i_from_j.compose(&c2).compose(&a3).compose(&c4);
    // Ad((A_{k+1}⋯A_4)⁻¹) for k = 1, 2, 3 (and the identity for k = 4).
    let t4 = c4;
    let t34 = a3.compose(&c4);
    let t234 = c2.compose(&t34);
    let mut sigma = s4;
    for (t, s) in [(&t234, s1), (&t34, &s2), (&t4, &s3)] {
        let ad = t.inverse().adjoint();
        sigma += ad * s * ad.transpose();
    }
    let r = e.log();
    let info: SMatrix<f64, D, D> = sigma.try_inverse()?;
    Some((r.transpose() * info * r)[(0, 0)])
}

/// Which loop edges are in the largest pairwise-consistent set (`true` for every odometry edge,
/// for loops not in `candidates`, and for loops that no other loop can be tested against).
/// `candidates[k]` marks the loops to test (e.g. those another gate let through).
pub fn consistent_loops<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    candidates: &[bool],
    gate_chi2: f64,
) -> Vec<bool> {
    let odometry = super::consistency::odometry_chain(edges);
    // The chains are the odometry's own: poses composed from the measurements along each run
    // (the given poses need not chain them, e.g. a g2o file's initial guess).
    let mut chained: Vec<G> = poses.to_vec();
    for k in 1..poses.len() {
        if let Some(e) = odometry.get(&(k - 1)) {
            chained[k] = chained[k - 1].compose(&e.i_from_j);
        }
    }
    let poses = &chained[..];
    let prefix = ChainPrefix::new(poses, &odometry);
    let loops: Vec<usize> = (0..edges.len())
        .filter(|&k| edges[k].kind == EdgeKind::Loop && candidates[k])
        .collect();
    // Each loop's measurement covariance, once (a loop takes part in L − 1 pairs).
    let covs: Vec<Option<SMatrix<f64, D, D>>> = loops
        .iter()
        .map(|&k| edges[k].information.try_inverse())
        .collect();
    let n = loops.len();
    let gate_chi2 = if gate_chi2 == FAMILY_GATE {
        family_gate(D, n)
    } else {
        gate_chi2
    };
    let words = n.div_ceil(64);
    // Consistency graph as bit rows; `testable[a]`: some pair with `a` could be evaluated.
    let mut adj = vec![0u64; n * words];
    let mut testable = vec![false; n];
    for a in 0..n {
        for b in a + 1..n {
            let (Some(s_a), Some(s_b)) = (&covs[a], &covs[b]) else {
                continue;
            };
            let (l, m) = (&edges[loops[a]], &edges[loops[b]]);
            let Some(c) = pair_chi2(&prefix, poses, (l, s_a), (m, s_b)) else {
                continue;
            };
            testable[a] = true;
            testable[b] = true;
            if c <= gate_chi2 {
                adj[a * words + b / 64] |= 1 << (b % 64);
                adj[b * words + a / 64] |= 1 << (a % 64);
            }
        }
    }
    let row = |a: usize| &adj[a * words..(a + 1) * words];
    let degree: Vec<u32> = (0..n)
        .map(|a| row(a).iter().map(|w| w.count_ones()).sum())
        .collect();
    let mut order: Vec<usize> = (0..n).filter(|&a| testable[a]).collect();
    order.sort_by_key(|&a| std::cmp::Reverse(degree[a]));
    let mut best: Vec<usize> = Vec::new();
    for &v in &order {
        if (degree[v] as usize) < best.len() {
            break; // sorted by degree: no later start can beat the best clique
        }
        let mut clique = vec![v];
        let mut cand: Vec<u64> = row(v).to_vec();
        loop {
            // The candidate of highest degree adjacent to the whole clique.
            let next = (0..n)
                .filter(|&u| cand[u / 64] >> (u % 64) & 1 == 1)
                .max_by_key(|&u| (degree[u], std::cmp::Reverse(u)));
            let Some(u) = next else { break };
            clique.push(u);
            for (c, r) in cand.iter_mut().zip(row(u)) {
                *c &= r;
            }
        }
        if clique.len() > best.len() {
            best = clique;
        }
    }
    let mut keep = vec![true; edges.len()];
    let mut in_best = vec![false; n];
    for &a in &best {
        in_best[a] = true;
    }
    for a in 0..n {
        if testable[a] && !in_best[a] {
            keep[loops[a]] = false;
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The χ² quantiles statrs gives match the tables: 22.458 / 24.322 at 0.999 for 6 / 7 degrees
    /// of freedom (the gates the optimiser uses), and the family-wise gate grows with the count.
    #[test]
    fn chi2_quantiles_match_the_tables() {
        assert!((family_gate(6, 2) - 22.458).abs() < 1e-3);
        assert!((family_gate(7, 2) - 24.322).abs() < 1e-3);
        let g = family_gate(6, 174);
        assert!(g > 30.0 && g < 40.0, "{g}");
    }
    use crate::pose_graph::Edge;
    use crate::synthetic::{Scenario, corrupt_loops, generate, half_extent};

    /// On a drifted two-lap graph with true loops every 10 keyframes, 10, 30, 50 and 70 % of the
    /// loops replaced by random ones: every random loop is left out and every true loop kept.
    #[test]
    fn random_loops_are_left_out_and_true_ones_kept() {
        let p = generate(&Scenario {
            nodes: 1000,
            laps: 2,
            loop_every: 10,
            false_loops: 0,
            seed: 5,
            ..Scenario::default()
        });
        let n_loops = p.edges.iter().filter(|e| e.kind == EdgeKind::Loop).count();
        for fraction in [0.1, 0.3, 0.5, 0.7] {
            let mut edges: Vec<Edge> = p.edges.clone();
            let extent = half_extent(&p.truth);
            let false_edges = corrupt_loops(&mut edges, p.truth.len(), fraction, extent, 7);
            let all = vec![true; edges.len()];
            let keep = consistent_loops(&p.initial, &edges, &all, FAMILY_GATE);
            let false_kept = false_edges.iter().filter(|&&k| keep[k]).count();
            let true_dropped = (0..edges.len())
                .filter(|&k| edges[k].kind == EdgeKind::Loop && !false_edges.contains(&k))
                .filter(|&k| !keep[k])
                .count();
            println!(
                "{fraction}: {} false of {n_loops} loops: {false_kept} kept, {true_dropped} true dropped",
                false_edges.len()
            );
            assert_eq!(false_kept, 0, "false loops kept at {fraction}");
            assert_eq!(true_dropped, 0, "true loops dropped at {fraction}");
        }
    }
}
