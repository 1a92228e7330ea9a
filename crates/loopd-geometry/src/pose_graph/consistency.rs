//! Odometry consistency of a loop, before it enters the optimisation.
//!
//! A loop `i ← j` whose nodes are joined by a chain of odometry edges `k ← k+1` is tested against
//! what the chain predicts. With `R_k = T_k⁻¹·T_{k+1}` the current relative poses along the
//! chain, `T_i⁻¹·T_j = R_i·R_{i+1}⋯R_{j−1}`. Perturbing each edge, `R_k ← R_k·Exp(δ_k)` with
//! `cov(δ_k) = Ω_k⁻¹`, moves the product by `Exp(ε)`, `ε = Σ_k Ad(S_k⁻¹)·δ_k` to first order,
//! where `S_k = R_{k+1}⋯R_{j−1}`. So the chain's covariance is
//!
//! `Σ_chain = Σ_k Ad(S_k⁻¹)·Ω_k⁻¹·Ad(S_k⁻¹)ᵀ`
//!
//! (rotation noise of an early edge becomes translation noise through the lever arm to `j`).
//! The loop's innovation `r = Log(z⁻¹·T_i⁻¹·T_j)` then has covariance `Σ_chain + Ω_loop⁻¹`, and
//! `χ² = rᵀ(Σ_chain + Ω_loop⁻¹)⁻¹r` follows χ²(7) for a true loop whose σ are right.
//!
//! **Why.** The robust optimisation anneals its kernel from a scale at which every loop counts,
//! so that true loops with large errors are not switched off early. With odometry declared as
//! loose, a set of mutually consistent false loops (perceptual aliasing) can then bend the chain
//! by many of its σ at small cost per edge, and after convergence their own χ² is small. The
//! innovation test compares each loop with the odometry's whole uncertainty between its nodes
//! before anything is bent: a loop several metres from where a chain with centimetres of
//! uncertainty puts it is refused whatever the other loops say.

use std::collections::HashMap;

use nalgebra::SMatrix;

use super::{EdgeKind, RelativeEdge};
use crate::lie::LieGroup;

/// The innovation χ² of loop edge `edges[loop_edge]` against the odometry chain between its
/// nodes at `poses`, or `None` if its nodes are not joined by consecutive odometry edges
/// (e.g. a loop between two sessions) or a covariance is singular.
pub fn loop_innovation_chi2<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    loop_edge: usize,
) -> Option<f64> {
    innovation(poses, &odometry_chain(edges), &edges[loop_edge])
}

/// [`loop_innovation_chi2`] for every loop edge (`None` for odometry edges and untestable loops),
/// in `O(n + loops)` rather than one chain walk per loop.
///
/// With `P_k = T_r⁻¹·T_k` along a run of consecutive odometry edges starting at node `r`, the
/// factor of edge `k` in the chain covariance is `Ad(S_k⁻¹) = Ad(P_b⁻¹)·Ad(P_{k+1})`, so
/// `Σ_chain(a, b) = Ad(P_b⁻¹)·(Q_b − Q_a)·Ad(P_b⁻¹)ᵀ` with the prefix sums
/// `Q_m = Σ_{r ≤ k < m} Ad(P_{k+1})·Ω_k⁻¹·Ad(P_{k+1})ᵀ`, computed once per graph.
pub fn loop_innovations<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
) -> Vec<Option<f64>> {
    let prefix = ChainPrefix::new(poses, &odometry_chain(edges));
    edges
        .iter()
        .map(|e| match e.kind {
            EdgeKind::Loop => prefix.innovation(poses, e),
            EdgeKind::Odometry => None,
        })
        .collect()
}

/// Prefix sums of the odometry chain's covariance (see [`loop_innovations`]).
pub(super) struct ChainPrefix<const D: usize> {
    /// First node of the run of consecutive odometry edges that node k belongs to.
    run: Vec<usize>,
    /// `Ad(P_k⁻¹)`, `P_k = T_run⁻¹·T_k`.
    ad_inv: Vec<SMatrix<f64, D, D>>,
    /// `Q_k`; `None` from the first singular edge covariance of a run on.
    q: Vec<Option<SMatrix<f64, D, D>>>,
}

impl<const D: usize> ChainPrefix<D> {
    pub(super) fn new<G: LieGroup<D>>(
        poses: &[G],
        odometry: &HashMap<usize, &RelativeEdge<G, D>>,
    ) -> Self {
        let n = poses.len();
        let (mut run, mut ad_inv, mut q) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        for k in 0..n {
            let linked = k > 0 && odometry.contains_key(&(k - 1));
            if !linked {
                run.push(k);
                ad_inv.push(SMatrix::<f64, D, D>::identity());
                q.push(Some(SMatrix::<f64, D, D>::zeros()));
                continue;
            }
            let r = run[k - 1];
            let p = G::between(&poses[r], &poses[k]);
            let ad = p.adjoint();
            let prev: Option<SMatrix<f64, D, D>> = q[k - 1];
            let next = prev.and_then(|sum| {
                let cov = odometry[&(k - 1)].information.try_inverse()?;
                Some(sum + ad * cov * ad.transpose())
            });
            run.push(r);
            ad_inv.push(p.inverse().adjoint());
            q.push(next);
        }
        Self { run, ad_inv, q }
    }

    /// Whether nodes `a` and `b` are joined by a run of consecutive odometry edges.
    pub(super) fn same_run(&self, a: usize, b: usize) -> bool {
        self.run[a] == self.run[b]
    }

    /// The chain `C(a, b) = T_a⁻¹·T_b` between two nodes of one run and the covariance of its
    /// right perturbation (for `a > b` that of the inverse of `C(b, a)`: `Ad(C(b, a))·Σ·Ad(C(b, a))ᵀ`);
    /// `None` across runs or past a singular edge covariance.
    pub(super) fn chain<G: LieGroup<D>>(
        &self,
        poses: &[G],
        a: usize,
        b: usize,
    ) -> Option<(G, SMatrix<f64, D, D>)> {
        if !self.same_run(a, b) {
            return None;
        }
        let (lo, hi) = (a.min(b), a.max(b));
        let diff = self.q[hi]? - self.q[lo]?;
        let sigma = self.ad_inv[hi] * diff * self.ad_inv[hi].transpose();
        let s = G::between(&poses[lo], &poses[hi]);
        if a <= b {
            Some((s, sigma))
        } else {
            let ad = s.adjoint();
            Some((s.inverse(), ad * sigma * ad.transpose()))
        }
    }

    fn innovation<G: LieGroup<D>>(&self, poses: &[G], l: &RelativeEdge<G, D>) -> Option<f64> {
        let (a, b) = (l.i.min(l.j), l.i.max(l.j));
        if a == b || b >= poses.len() {
            return None;
        }
        let (s, sigma) = self.chain(poses, a, b)?;
        finish(s, sigma, l)
    }
}

/// The odometry edges `k ← k+1`, by `k`.
pub(super) fn odometry_chain<G, const D: usize>(
    edges: &[RelativeEdge<G, D>],
) -> HashMap<usize, &RelativeEdge<G, D>> {
    edges
        .iter()
        .filter(|e| e.kind == EdgeKind::Odometry && e.j == e.i + 1)
        .map(|e| (e.i, e))
        .collect()
}

fn innovation<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    odometry: &HashMap<usize, &RelativeEdge<G, D>>,
    l: &RelativeEdge<G, D>,
) -> Option<f64> {
    let (a, b) = (l.i.min(l.j), l.i.max(l.j));
    if a == b || b >= poses.len() {
        return None;
    }
    // Σ of T_a⁻¹·T_b, accumulated from the far end: S = R_{k+1}⋯R_{b−1}.
    let mut sigma = SMatrix::<f64, D, D>::zeros();
    let mut s = G::identity();
    for k in (a..b).rev() {
        let e = odometry.get(&k)?;
        let cov = e.information.try_inverse()?;
        let ad = s.inverse().adjoint();
        sigma += ad * cov * ad.transpose();
        s = poses[k].inverse().compose(&poses[k + 1]).compose(&s);
    }
    finish(s, sigma, l)
}

/// The innovation χ² of loop `l` given `s = T_a⁻¹·T_b` (a < b its nodes) from the chain and the
/// chain's covariance Σ of the right perturbation of `s`.
fn finish<G: LieGroup<D>, const D: usize>(
    s: G,
    sigma: SMatrix<f64, D, D>,
    l: &RelativeEdge<G, D>,
) -> Option<f64> {
    let a = l.i.min(l.j);
    // `s` is T_a⁻¹·T_b. The loop measures T_i⁻¹·T_j; for i > j that is the inverse, whose
    // right perturbation is −Ad(T_a⁻¹·T_b)·ε.
    let (rel, sigma) = if l.i == a {
        (s, sigma)
    } else {
        let ad = s.adjoint();
        (s.inverse(), ad * sigma * ad.transpose())
    };
    let r = l.i_from_j.inverse().compose(&rel).log();
    let total = sigma + l.information.try_inverse()?;
    let info = total.try_inverse()?;
    Some((r.transpose() * info * r)[(0, 0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose_graph::Edge;
    use crate::sim3::{Matrix7, Sim3, Vector7};
    use nalgebra::{UnitQuaternion, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A standard normal draw (Box–Muller).
    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn diag(sigma: [f64; 7]) -> Matrix7 {
        Matrix7::from_diagonal(&Vector7::from_iterator(sigma.iter().map(|s| 1.0 / (s * s))))
    }

    /// A curving chain of `n` true poses.
    fn truth(n: usize) -> Vec<Sim3> {
        (0..n)
            .map(|k| {
                let a = 0.05 * k as f64;
                Sim3::from_parts(
                    UnitQuaternion::from_euler_angles(0.0, a, 0.3 * a.sin()),
                    Vector3::new(a.cos(), 0.2 * a, a.sin()),
                    1.0,
                )
            })
            .collect()
    }

    /// Odometry along the true poses `t` with noise of σ `sigma` per step (information
    /// `diag(1/σ²)`), and poses chained from it; with `jitter > 0` each pose is further moved by
    /// `jitter` times its step's noise, so the poses no longer chain the odometry exactly.
    fn noisy_chain(
        t: &[Sim3],
        sigma: [f64; 7],
        rng: &mut ChaCha8Rng,
        jitter: f64,
    ) -> (Vec<Sim3>, Vec<Edge>) {
        let mut poses = vec![t[0]];
        let mut edges = Vec::new();
        for k in 0..t.len() - 1 {
            let noise = Vector7::from_iterator(sigma.iter().map(|s| s * normal(rng)));
            let z = t[k]
                .inverse()
                .compose(&t[k + 1])
                .compose(&Sim3::exp(&noise));
            poses.push(poses[k].compose(&z).compose(&Sim3::exp(&(noise * jitter))));
            edges.push(Edge {
                i: k,
                j: k + 1,
                i_from_j: z,
                information: diag(sigma),
                kind: EdgeKind::Odometry,
            });
        }
        (poses, edges)
    }

    /// The prefix-sum evaluation of every loop at once equals the chain walk of each loop, for
    /// loops in both directions, short and long, and across a gap in the odometry (no test).
    #[test]
    fn prefix_sums_match_the_chain_walk() {
        let n = 60;
        let t = truth(n);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let odo_sigma = [0.01, 0.02, 0.01, 0.005, 0.004, 0.006, 0.002];
        let (poses, mut edges) = noisy_chain(&t, odo_sigma, &mut rng, 0.5);
        edges.remove(40);
        for &(i, j) in &[
            (0, 39),
            (39, 2),
            (5, 6),
            (10, 30),
            (45, 59),
            (30, 50),
            (59, 41),
        ] {
            edges.push(Edge {
                i,
                j,
                i_from_j: t[i].inverse().compose(&t[j]),
                information: diag([0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 0.02]),
                kind: EdgeKind::Loop,
            });
        }
        let all = loop_innovations(&poses, &edges);
        for (k, e) in edges.iter().enumerate() {
            let want = match e.kind {
                EdgeKind::Loop => loop_innovation_chi2(&poses, &edges, k),
                EdgeKind::Odometry => None,
            };
            match (all[k], want) {
                (Some(a), Some(b)) => {
                    assert!((a - b).abs() <= 1e-9 * b.max(1.0), "edge {k}: {a} vs {b}")
                }
                (a, b) => assert_eq!(a, b, "edge {k}"),
            }
        }
        assert!(all[edges.len() - 2].is_none(), "across the gap: untestable");
    }

    /// Draws odometry with the edges' noise, and a loop 0 ← n−1 measured exactly; over many draws
    /// the innovation χ² averages 7, its dimension, so the propagation (lever arms included) is
    /// right. Then a loop 3 units off is far outside the gate.
    #[test]
    fn innovation_follows_chi2_of_seven_and_refuses_a_distant_loop() {
        let n = 30;
        let t = truth(n);
        let odo_sigma = [0.01, 0.01, 0.01, 0.005, 0.005, 0.005, 0.002];
        let loop_sigma = [0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.01];
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (mut sum, runs) = (0.0, 400);
        let mut last = None;
        for _ in 0..runs {
            let (poses, mut edges) = noisy_chain(&t, odo_sigma, &mut rng, 0.0);
            let noise = Vector7::from_iterator(loop_sigma.iter().map(|s| s * normal(&mut rng)));
            edges.push(Edge {
                i: 0,
                j: n - 1,
                i_from_j: t[0]
                    .inverse()
                    .compose(&t[n - 1])
                    .compose(&Sim3::exp(&noise)),
                information: diag(loop_sigma),
                kind: EdgeKind::Loop,
            });
            sum += loop_innovation_chi2(&poses, &edges, n - 1).unwrap();
            last = Some((poses, edges));
        }
        let mean = sum / runs as f64;
        assert!((6.0..8.0).contains(&mean), "mean χ² {mean}");

        let (poses, mut edges) = last.unwrap();
        let far = Sim3::from_parts(
            UnitQuaternion::identity(),
            Vector3::new(3.0, -1.0, 0.0),
            1.0,
        );
        edges[n - 1].i_from_j = edges[n - 1].i_from_j.compose(&far);
        assert!(loop_innovation_chi2(&poses, &edges, n - 1).unwrap() > 1000.0);
        // The same loop written the other way round (j ← i) is refused as well.
        let mut flipped = edges.clone();
        flipped[n - 1] = Edge {
            i: n - 1,
            j: 0,
            i_from_j: edges[n - 1].i_from_j.inverse(),
            ..edges[n - 1]
        };
        assert!(loop_innovation_chi2(&poses, &flipped, n - 1).unwrap() > 1000.0);
        // Without a chain (a missing odometry edge) there is nothing to test.
        edges.remove(10);
        assert_eq!(loop_innovation_chi2(&poses, &edges, n - 2), None);
    }
}
