//! loopd's SE(3) optimiser on the standard g2o benchmarks (`shared/data/pgo_g2o`) against GTSAM
//! 4.3's Levenberg–Marquardt (`tests/fixtures/gtsam_pgo.json`, written by
//! `tools/reference/pgo/make_fixtures.py`): the initial error equals GTSAM's to 1e-9 relative
//! (same residual, information layout and ½), and the final error is at most GTSAM's + 1e-6
//! relative. The shared folder is `LOOPD_SHARED`, else the nearest `shared/` with a `data/` above
//! the crate.

use std::path::{Path, PathBuf};

use loopd_geometry::PoseGraphParams;
use loopd_geometry::g2o::{self, G2oGraph};
use loopd_geometry::pose_graph::{half_chi2, optimize};

fn shared_dir() -> PathBuf {
    if let Ok(p) = std::env::var("LOOPD_SHARED") {
        return PathBuf::from(p);
    }
    let mut dir = Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf();
    loop {
        let cand = dir.join("shared");
        if cand.join("data").is_dir() {
            return cand;
        }
        assert!(
            dir.pop(),
            "no shared/data above the crate; set LOOPD_SHARED"
        );
    }
}

fn check(name: &str) {
    let fixture: serde_json::Value =
        serde_json::from_str(include_str!("fixtures/gtsam_pgo.json")).expect("fixture");
    let want = &fixture["files"][name];
    let path = shared_dir()
        .join("data/pgo_g2o")
        .join(format!("{name}.g2o"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let G2oGraph::Se3(g) = g2o::parse(&text).expect("parse") else {
        panic!("{name}: an SE(3) graph");
    };
    let initial = half_chi2(&g.poses, &g.edges);
    let gtsam_initial = want["initial_error"].as_f64().unwrap();
    assert!(
        (initial - gtsam_initial).abs() <= 1e-9 * gtsam_initial,
        "{name}: initial error {initial} vs GTSAM {gtsam_initial}"
    );
    let r = optimize(&g.poses, &g.edges, &PoseGraphParams::least_squares()).expect("optimize");
    let fin = half_chi2(&r.poses, &g.edges);
    let gtsam_final = want["final_error"].as_f64().unwrap();
    println!(
        "{name}: loopd {fin} ({} iterations), GTSAM {gtsam_final} ({})",
        r.iterations, want["iterations"]
    );
    assert!(
        fin <= gtsam_final * (1.0 + 1e-6),
        "{name}: final error {fin} above GTSAM's {gtsam_final}"
    );
    assert_eq!(r.poses[0], g.poses[0], "the gauge stays put");
}

#[test]
fn small_grid_reaches_gtsams_error() {
    check("smallGrid3D");
}

#[test]
fn parking_garage_reaches_gtsams_error() {
    check("parking-garage");
}

#[test]
fn sphere2500_reaches_gtsams_error() {
    check("sphere2500");
}

#[test]
fn torus3d_reaches_gtsams_error() {
    check("torus3D");
}

/// smallGrid3D with `fraction` of its loops replaced by random false loops, their measurements
/// spread over the map (the half-size of the solution's bounding box; seed 7): the graph, its
/// corrupted edges and the indices of the false ones.
fn corrupted_small_grid(
    fraction: f64,
) -> (
    g2o::Graph<loopd_geometry::SE3, 6>,
    Vec<loopd_geometry::Se3Edge>,
    Vec<usize>,
) {
    use loopd_geometry::synthetic::{corrupt_loops, half_extent};
    let path = shared_dir().join("data/pgo_g2o/smallGrid3D.g2o");
    let G2oGraph::Se3(g) = g2o::parse(&std::fs::read_to_string(&path).unwrap()).unwrap() else {
        panic!("an SE(3) graph");
    };
    let solution = optimize(&g.poses, &g.edges, &PoseGraphParams::least_squares()).unwrap();
    let extent = half_extent(&solution.poses);
    let mut edges = g.edges.clone();
    let false_edges = corrupt_loops(&mut edges, g.poses.len(), fraction, extent, 7);
    (g, edges, false_edges)
}

/// GNC-TLS on smallGrid3D with 30 % of its loops replaced by random false loops (as the GNC
/// paper corrupts the benchmarks; it reports robustness to 70–80 %): every false loop is flagged,
/// no true one, and the solution is the outlier-free optimum (the same graph without its false
/// loops, solved by least squares) to 1e-4 m.
#[test]
fn gnc_recovers_the_outlier_free_solution_at_30_percent_false_loops() {
    use loopd_geometry::LoopStatus;
    use loopd_geometry::pose_graph::Robustness;
    use loopd_geometry::synthetic::{max_difference, without_edges};
    let (g, edges, false_edges) = corrupted_small_grid(0.3);
    assert!(false_edges.len() > 40);
    let inliers = without_edges(&edges, &false_edges);
    let clean = optimize(&g.poses, &inliers, &PoseGraphParams::least_squares()).unwrap();
    let gnc = optimize(
        &g.poses,
        &edges,
        &PoseGraphParams::with_robustness(Robustness::Gnc, 6),
    )
    .unwrap();
    for l in &gnc.loops {
        let is_false = false_edges.binary_search(&l.edge).is_ok();
        assert_eq!(
            l.status != LoopStatus::Accepted,
            is_false,
            "loop edge {}: {l:?}",
            l.edge
        );
    }
    let d = max_difference(&gnc.poses, &clean.poses);
    assert!(d < 1e-4, "{d} m from the outlier-free solution");
    // Plain least squares is pulled far off by the same false loops (the test has teeth).
    let plain = optimize(&g.poses, &edges, &PoseGraphParams::least_squares()).unwrap();
    assert!(max_difference(&plain.poses, &clean.poses) > 0.5);
}

/// PCM + GNC on smallGrid3D with half of its loops replaced by random false loops: PCM's largest
/// pairwise-consistent set leaves out every false loop and at most 5 % of the true ones, where
/// GNC alone keeps a false loop (its solution is then metres off).
#[test]
fn pcm_leaves_out_every_false_loop_at_50_percent() {
    use loopd_geometry::LoopStatus;
    use loopd_geometry::pose_graph::Robustness;
    let (g, edges, false_edges) = corrupted_small_grid(0.5);
    let flagged = |r: &loopd_geometry::PoseGraphResult<_>, want_false: bool| {
        r.loops
            .iter()
            .filter(|l| false_edges.binary_search(&l.edge).is_ok() == want_false)
            .filter(|l| l.status != LoopStatus::Accepted)
            .count()
    };
    let pcm = optimize(
        &g.poses,
        &edges,
        &PoseGraphParams::with_robustness(Robustness::PcmGnc, 6),
    )
    .unwrap();
    let true_loops = pcm.loops.len() - false_edges.len();
    assert_eq!(flagged(&pcm, true), false_edges.len(), "false loops kept");
    assert!(
        flagged(&pcm, false) * 20 <= true_loops,
        "{} of {true_loops} true loops left out",
        flagged(&pcm, false)
    );
    let gnc = optimize(
        &g.poses,
        &edges,
        &PoseGraphParams::with_robustness(Robustness::Gnc, 6),
    )
    .unwrap();
    assert!(
        flagged(&gnc, true) < false_edges.len(),
        "GNC alone keeps a false loop"
    );
}
