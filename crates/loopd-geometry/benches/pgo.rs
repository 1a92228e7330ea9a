//! PGO benchmark: synthetic 2-lap Sim(3) loops with drift, true loops every 10 keyframes and 5 %
//! false loops. Prints time and final error. Usage: `pgo [--reference] [N ...]` (default 1000
//! 10000 100000). With `--reference` it also runs `optimize_reference` (the quadrature Jacobians
//! and full annealing of the first implementation) on the same graph and prints its time and the
//! largest position difference between the two solutions.
//!
//! The `update_s` column is the incremental case of a map server: the graph is solved without its
//! newest true loop (the one with the largest query node), then that loop arrives and the graph is
//! solved again warm-started at the previous solution, as the server re-optimises from the latest
//! revision, with the loops it rejected passed as settled (`optimize_from`); `update_s` /
//! `update_its` are that second solve's time and iterations, `update_diff_m` its largest position
//! difference to the cold solve of the whole graph and `same_status` whether every loop got the
//! same status. (The
//! server's odometry-consistency gate is off here: with this scenario's drift it refuses every
//! loop.)

use std::time::Instant;

use loopd_geometry::pose_graph::{optimize, optimize_from, optimize_reference};
use loopd_geometry::synthetic::{
    Scenario, generate, hold_out_newest_loop, max_difference, position_error,
    rejected_with_held_out,
};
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
        "{:>8} {:>7} {:>6} {:>9} {:>6} {:>12} {:>12} {:>10} {:>9} {:>10} {:>14} {:>12}{}",
        "nodes",
        "edges",
        "false",
        "time_s",
        "iters",
        "rmse0_m",
        "rmse_m",
        "flagged",
        "update_s",
        "update_its",
        "update_diff_m",
        "same_status",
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
        let (update_s, update_its, update_diff, same) = incremental_update(&p, &res);
        print!(
            "{n:>8} {:>7} {:>6} {dt:>9.3} {:>6} {rmse0:>12.4} {rmse:>12.5} {flagged:>10} {update_s:>9.3} {update_its:>10} {update_diff:>14.2e} {same:>12}",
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

/// Time and iterations of re-solving after the newest true loop arrives, warm-started at the
/// solution without it.
fn incremental_update(
    p: &loopd_geometry::synthetic::Problem,
    cold: &loopd_geometry::PoseGraphResult,
) -> (f64, usize, f64, bool) {
    let (newest, without) = hold_out_newest_loop(p);
    let params = PoseGraphParams::default();
    let before = optimize(&p.initial, &without, &params).expect("pgo");
    let settled = rejected_with_held_out(&before, newest);
    let t = Instant::now();
    let after = optimize_from(&before.poses, &p.edges, &params, &settled).expect("pgo");
    let dt = t.elapsed().as_secs_f64();
    let statuses =
        |r: &loopd_geometry::PoseGraphResult| r.loops.iter().map(|l| l.status).collect::<Vec<_>>();
    (
        dt,
        after.iterations,
        max_difference(&after.poses, &cold.poses),
        statuses(&after) == statuses(cold),
    )
}
