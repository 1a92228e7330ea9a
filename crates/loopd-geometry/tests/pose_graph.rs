//! Sim(3) pose-graph optimisation on synthetic loops with drift and false loops.

use loopd_geometry::pose_graph::{marginal_covariances, optimize};
use loopd_geometry::synthetic::{Scenario, generate, max_difference, position_error};
use loopd_geometry::{EdgeKind, LieGroup, Matrix7, Sim3, Vector7, relative_residual};
use loopd_geometry::{LoopStatus, PoseGraphParams};

#[test]
fn one_loop_edge_corrects_sim3_drift() {
    let sc = Scenario {
        nodes: 1000,
        laps: 1,
        ..Scenario::default()
    };
    let p = generate(&sc);
    let (rmse0, max0) = position_error(&p.initial, &p.truth);
    let res = optimize(&p.initial, &p.edges, &PoseGraphParams::default()).expect("pgo");
    let (rmse, max) = position_error(&res.poses, &p.truth);
    // Same scenario without drift: the error noise alone leaves after optimisation.
    let sc0 = Scenario {
        drift: [0.0; 7],
        ..sc
    };
    let p0 = generate(&sc0);
    let res0 = optimize(&p0.initial, &p0.edges, &PoseGraphParams::default()).expect("pgo");
    let (rmse_noise, max_noise) = position_error(&res0.poses, &p0.truth);
    let s_end = res.poses[999].scale / p.truth[999].scale;
    println!(
        "drifted rmse {rmse0:.4} max {max0:.4}; corrected rmse {rmse:.5} max {max:.5}; noise-only \
         rmse {rmse_noise:.5} max {max_noise:.5}; final scale ratio {s_end:.6}; iters {}; loops {:?}",
        res.iterations, res.loops
    );
    assert!(rmse0 > 1.0, "scenario must drift by metres, got {rmse0}");
    // Measured: 6.14 m → 0.077 m (≈ 16× the noise-only error). A constant per-step bias is not
    // the noise the graph models: one loop edge gives 7 constraints, and least squares spreads
    // the loop residual as the minimum-information-norm correction c_k ∝ Ω⁻¹·Ad_kᵀ·λ, which
    // differs from the true correction −bias wherever the adjoints Ad_k (the frames along the
    // circle) differ. What the graph can promise, the truth within its own posterior noise, is
    // `one_loop_edge_brings_random_walk_drift_within_the_posterior_noise`.
    assert!(rmse < 0.02 * rmse0, "rmse {rmse} vs initial {rmse0}");
    assert!(max < 0.15, "max error {max} m");
    assert!((s_end - 1.0).abs() < 1e-3, "scale drift left: {s_end}");
    assert!(rmse_noise < 0.01, "noise-only scenario: rmse {rmse_noise}");
    assert_eq!(res.loops[0].status, LoopStatus::Accepted);
}

/// Mean normalised estimation error squared over `nodes`: `δ_kᵀ Σ_k⁻¹ δ_k` with
/// `δ_k = Log(T̂_k⁻¹·T_k)` (the right perturbation that takes the estimate to the truth) and
/// `Σ_k` its marginal covariance. For a consistent estimator its expectation is 7 (χ²(7)).
fn mean_nees(est: &[Sim3], truth: &[Sim3], cov: &[Matrix7], nodes: &[usize]) -> f64 {
    let sum: f64 = nodes
        .iter()
        .zip(cov)
        .map(|(&k, c)| {
            let d = est[k].inverse().compose(&truth[k]).log();
            let c_inv = c.try_inverse().expect("covariance is invertible");
            (d.transpose() * c_inv * d)[(0, 0)]
        })
        .sum();
    sum / nodes.len() as f64
}

/// Position standard deviation (m) of node k from its covariance: `√tr(sR·Σ_ρρ·(sR)ᵀ)`.
fn position_sigma(pose: &Sim3, cov: &Matrix7) -> f64 {
    let sr = pose.rotation.to_rotation_matrix().into_inner() * pose.scale;
    let c = cov.fixed_view::<3, 3>(0, 0);
    (sr * c * sr.transpose()).trace().sqrt()
}

/// Drift that is the graph's own noise: every odometry step is the true motion times
/// `Exp(n)`, `n ~ N(0, Ω⁻¹)` with the information matrix the edges carry, so rotation, translation
/// and scale random-walk away from the truth (metres over the loop). One loop edge must bring the
/// trajectory back to the truth within the noise the graph itself predicts once the loop is
/// closed: the normalised estimation error squared (NEES) of every node, against the marginal
/// covariances of the loop-closed graph, averages χ²(7)'s mean of 7 over the nodes of 20 seeds.
/// The same covariances computed on the odometry chain alone make the chained odometry's NEES ≈ 7
/// too (the covariance computation is right), while the drifted chain measured against the
/// loop-closed covariances is far outside them (the loop is what brings the error within noise).
#[test]
fn one_loop_edge_brings_random_walk_drift_within_the_posterior_noise() {
    let sigma = [2e-3, 2e-3, 2e-3, 1e-3, 1e-3, 1e-3, 1e-3];
    let nodes: Vec<usize> = (1..1000).collect();
    let seeds = 20u64;
    let (mut after, mut chain, mut chain_vs_loop) = (0.0, 0.0, 0.0);
    let (mut rmse_before, mut rmse_after, mut sd_after) = (0.0, 0.0, 0.0);
    for seed in 0..seeds {
        let p = generate(&Scenario {
            nodes: 1000,
            laps: 1,
            drift: [0.0; 7],
            sigma,
            info_sigma: sigma,
            seed,
            ..Scenario::default()
        });
        let res = optimize(&p.initial, &p.edges, &PoseGraphParams::default()).expect("pgo");
        assert_eq!(res.loops[0].status, LoopStatus::Accepted, "seed {seed}");
        let cov_loop = marginal_covariances(&res.poses, &p.edges, &nodes).expect("covariances");
        let odometry: Vec<_> = p
            .edges
            .iter()
            .copied()
            .filter(|e| e.kind == EdgeKind::Odometry)
            .collect();
        let cov_chain = marginal_covariances(&p.initial, &odometry, &nodes).expect("covariances");
        let n_after = mean_nees(&res.poses, &p.truth, &cov_loop, &nodes);
        let n_chain = mean_nees(&p.initial, &p.truth, &cov_chain, &nodes);
        let n_chain_loop = mean_nees(&p.initial, &p.truth, &cov_loop, &nodes);
        let (r0, _) = position_error(&p.initial, &p.truth);
        let (r1, _) = position_error(&res.poses, &p.truth);
        let sd = (nodes
            .iter()
            .zip(&cov_loop)
            .map(|(&k, c)| position_sigma(&res.poses[k], c).powi(2))
            .sum::<f64>()
            / nodes.len() as f64)
            .sqrt();
        println!(
            "seed {seed}: position rmse {r0:.3} m -> {r1:.3} m (posterior sd {sd:.3} m); NEES after \
             {n_after:.2}, chain {n_chain:.2}, chain vs loop-closed {n_chain_loop:.1}"
        );
        after += n_after;
        chain += n_chain;
        chain_vs_loop += n_chain_loop;
        rmse_before += r0;
        rmse_after += r1;
        sd_after += sd;
    }
    let k = seeds as f64;
    let (after, chain, chain_vs_loop) = (after / k, chain / k, chain_vs_loop / k);
    println!(
        "mean over {seeds} seeds: position rmse {:.3} m -> {:.3} m, posterior sd {:.3} m; NEES \
         after {after:.2}, chain {chain:.2}, chain vs loop-closed {chain_vs_loop:.1}",
        rmse_before / k,
        rmse_after / k,
        sd_after / k
    );
    assert!(rmse_before / k > 0.5, "the scenario must drift");
    assert!((5.0..9.0).contains(&after), "NEES after the loop {after}");
    assert!((5.0..9.0).contains(&chain), "NEES of the chain {chain}");
    assert!(
        chain_vs_loop > 50.0,
        "drift against loop-closed noise {chain_vs_loop}"
    );
}

fn multi_loop(false_loops: usize) -> loopd_geometry::synthetic::Problem {
    generate(&Scenario {
        nodes: 1200,
        laps: 2,
        loop_every: 10,
        false_loops,
        seed: 7,
        ..Scenario::default()
    })
}

#[test]
fn false_loops_are_rejected_and_kernel_is_needed() {
    let clean = multi_loop(0);
    let params = PoseGraphParams::default();
    let ref_sol = optimize(&clean.initial, &clean.edges, &params).expect("clean");
    let n_edges = clean.edges.len();
    let dirty = multi_loop(n_edges / 10);
    assert_eq!(dirty.false_loop_edges.len(), n_edges / 10);
    let robust = optimize(&dirty.initial, &dirty.edges, &params).expect("robust");
    let d_robust = max_difference(&robust.poses, &ref_sol.poses);
    let flagged: Vec<usize> = robust
        .loops
        .iter()
        .filter(|l| l.status != LoopStatus::Accepted)
        .map(|l| l.edge)
        .collect();
    let no_kernel = PoseGraphParams {
        kernel: None,
        ..params
    };
    let plain = optimize(&dirty.initial, &dirty.edges, &no_kernel).expect("no kernel");
    let d_plain = max_difference(&plain.poses, &ref_sol.poses);
    let (rmse_ref, _) = position_error(&ref_sol.poses, &clean.truth);
    println!(
        "clean rmse vs truth {rmse_ref:.5}; robust max diff {d_robust:.6} m; without kernel {d_plain:.4} m; \
         flagged {} of {} false; iters {}",
        flagged.len(),
        dirty.false_loop_edges.len(),
        robust.iterations
    );
    assert!(
        d_robust < 0.01,
        "robust solution {d_robust} m from the outlier-free one"
    );
    for f in &dirty.false_loop_edges {
        assert!(flagged.contains(f), "false loop {f} not flagged");
    }
    assert!(
        d_plain > 0.01,
        "without the kernel the false loops must break the bound, got {d_plain}"
    );
}

/// The edge Jacobians the solver uses, against central finite differences of the residual
/// itself, on every edge of a drifted graph with false loops: odometry residuals (series
/// `J_r⁻¹`), drifted loops and false loops with residual rotations up to π (quadrature branch).
#[test]
fn edge_jacobians_match_finite_differences_on_a_drifted_graph() {
    let p = generate(&Scenario {
        nodes: 400,
        laps: 2,
        loop_every: 10,
        false_loops: 5,
        seed: 3,
        ..Scenario::default()
    });
    let h = 1e-6;
    let fd = |f: &dyn Fn(&Vector7) -> Vector7| {
        let mut j = loopd_geometry::Matrix7::zeros();
        for k in 0..7 {
            let mut d = Vector7::zeros();
            d[k] = h;
            j.set_column(k, &((f(&d) - f(&(-d))) / (2.0 * h)));
        }
        j
    };
    let (mut series, mut quadrature) = (0, 0);
    for e in &p.edges {
        let (t_i, t_j) = (p.initial[e.i], p.initial[e.j]);
        let rr = relative_residual(&t_i, &t_j, &e.i_from_j).expect("residual");
        let r = rr.residual;
        if (r.fixed_rows::<3>(3).norm_squared() + r[6] * r[6]).sqrt() <= 0.3 {
            series += 1;
        } else {
            quadrature += 1;
        }
        // Stay clear of the θ = π cut of the logarithm, where the residual jumps.
        if r.fixed_rows::<3>(3).norm() > std::f64::consts::PI - 1e-3 {
            continue;
        }
        let res = |a: &Sim3, b: &Sim3| relative_residual(a, b, &e.i_from_j).expect("r").residual;
        let num_i = fd(&|d| res(&t_i.compose(&Sim3::exp(d)), &t_j));
        let num_j = fd(&|d| res(&t_i, &t_j.compose(&<Sim3 as LieGroup<7>>::exp(d))));
        let scale = 1.0 + rr.d_i.norm();
        assert!(
            (rr.d_i - num_i).norm() < 1e-6 * scale,
            "edge {}-{} d_i: {:e}",
            e.i,
            e.j,
            (rr.d_i - num_i).norm()
        );
        assert!(
            (rr.d_j - num_j).norm() < 1e-6 * (1.0 + rr.d_j.norm()),
            "edge {}-{} d_j",
            e.i,
            e.j
        );
    }
    println!("{series} edges on the series branch, {quadrature} on the quadrature branch");
    assert!(series > 300 && quadrature > 0, "{series} / {quadrature}");
}
