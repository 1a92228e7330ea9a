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

use super::{Edge, EdgeKind};
use crate::sim3::{Matrix7, Sim3};

/// The innovation χ² of loop edge `edges[loop_edge]` against the odometry chain between its
/// nodes at `poses`, or `None` if its nodes are not joined by consecutive odometry edges
/// (e.g. a loop between two sessions) or a covariance is singular.
pub fn loop_innovation_chi2(poses: &[Sim3], edges: &[Edge], loop_edge: usize) -> Option<f64> {
    innovation(poses, &odometry_chain(edges), &edges[loop_edge])
}

/// [`loop_innovation_chi2`] for every loop edge (`None` for odometry edges and untestable loops).
pub fn loop_innovations(poses: &[Sim3], edges: &[Edge]) -> Vec<Option<f64>> {
    let odometry = odometry_chain(edges);
    edges
        .iter()
        .map(|e| match e.kind {
            EdgeKind::Loop => innovation(poses, &odometry, e),
            EdgeKind::Odometry => None,
        })
        .collect()
}

/// The odometry edges `k ← k+1`, by `k`.
fn odometry_chain(edges: &[Edge]) -> HashMap<usize, &Edge> {
    edges
        .iter()
        .filter(|e| e.kind == EdgeKind::Odometry && e.j == e.i + 1)
        .map(|e| (e.i, e))
        .collect()
}

fn innovation(poses: &[Sim3], odometry: &HashMap<usize, &Edge>, l: &Edge) -> Option<f64> {
    let (a, b) = (l.i.min(l.j), l.i.max(l.j));
    if a == b || b >= poses.len() {
        return None;
    }
    // Σ of T_a⁻¹·T_b, accumulated from the far end: S = R_{k+1}⋯R_{b−1}.
    let mut sigma = Matrix7::zeros();
    let mut s = Sim3::identity();
    for k in (a..b).rev() {
        let e = odometry.get(&k)?;
        let cov = e.information.try_inverse()?;
        let ad = s.inverse().adjoint();
        sigma += ad * cov * ad.transpose();
        s = poses[k].inverse().compose(&poses[k + 1]).compose(&s);
    }
    // `s` is now T_a⁻¹·T_b. The loop measures T_i⁻¹·T_j; for i > j that is the inverse, whose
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
    use crate::sim3::Vector7;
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
            let mut poses = vec![t[0]];
            let mut edges = Vec::new();
            for k in 0..n - 1 {
                let noise = Vector7::from_iterator(odo_sigma.iter().map(|s| s * normal(&mut rng)));
                let z = t[k]
                    .inverse()
                    .compose(&t[k + 1])
                    .compose(&Sim3::exp(&noise));
                poses.push(poses[k].compose(&z));
                edges.push(Edge {
                    i: k,
                    j: k + 1,
                    i_from_j: z,
                    information: diag(odo_sigma),
                    kind: EdgeKind::Odometry,
                });
            }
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
