//! PGO benchmark: synthetic 2-lap Sim(3) loops with drift, true loops every 10 keyframes and 5 %
//! false loops. Prints time and final error. Usage: `pgo [--reference] [N ...]` (default 1000
//! 10000 100000). With `--reference` it also runs `optimize_reference` (the quadrature Jacobians
//! and full annealing of the first implementation) on the same graph and prints its time and the
//! largest position difference between the two solutions.

use std::time::Instant;

use loopd_geometry::pose_graph::{optimize, optimize_reference};
use loopd_geometry::synthetic::{Scenario, generate, max_difference, position_error};
use loopd_geometry::{LoopStatus, PoseGraphParams};

fn main() {
    let reference = std::env::args().any(|a| a == "--reference");
    let sizes: Vec<usize> = {
        let a: Vec<usize> = std::env::args()
            .skip(1)
            .filter_map(|s| s.parse().ok())
            .collect();
        if a.is_empty() {
            vec![1000, 10_000, 100_000]
        } else {
            a
        }
    };
    println!(
        "{:>8} {:>7} {:>6} {:>9} {:>6} {:>12} {:>12} {:>10}{}",
        "nodes",
        "edges",
        "false",
        "time_s",
        "iters",
        "rmse0_m",
        "rmse_m",
        "flagged",
        if reference {
            "   ref_time_s ref_iters  max_diff_m"
        } else {
            ""
        }
    );
    for n in sizes {
        let sc = Scenario {
            nodes: n,
            laps: 2,
            loop_every: 10,
            radius: 20.0 * (n as f64 / 1000.0).sqrt(),
            seed: 42,
            ..Scenario::default()
        };
        let loops = n / 2 / 10;
        let p = generate(&Scenario {
            false_loops: loops / 20,
            ..sc
        });
        let (rmse0, _) = position_error(&p.initial, &p.truth);
        let t = Instant::now();
        let res = optimize(&p.initial, &p.edges, &PoseGraphParams::default()).expect("pgo");
        let dt = t.elapsed().as_secs_f64();
        let (rmse, _) = position_error(&res.poses, &p.truth);
        let flagged = res
            .loops
            .iter()
            .filter(|l| l.status != LoopStatus::Accepted)
            .count();
        print!(
            "{n:>8} {:>7} {:>6} {dt:>9.3} {:>6} {rmse0:>12.4} {rmse:>12.5} {flagged:>10}",
            p.edges.len(),
            p.false_loop_edges.len(),
            res.iterations
        );
        if reference {
            let t = Instant::now();
            let r = optimize_reference(&p.initial, &p.edges, &PoseGraphParams::default())
                .expect("reference pgo");
            let dt_ref = t.elapsed().as_secs_f64();
            let d = max_difference(&res.poses, &r.poses);
            print!("{dt_ref:>13.3} {:>9} {d:>11.2e}", r.iterations);
        }
        println!();
    }
}
