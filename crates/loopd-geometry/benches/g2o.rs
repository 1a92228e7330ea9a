//! The standard 3-D pose-graph benchmarks against GTSAM, side by side in one run.
//!
//! For each g2o file (default: smallGrid3D, parking-garage, sphere2500, torus3D under
//! `$LOOPD_SHARED/data/pgo_g2o`, `LOOPD_SHARED` defaulting to `../shared`), loopd's SE(3)
//! Levenberg–Marquardt ([`PoseGraphParams::least_squares`], node 0 fixed, as `loopd graph
//! optimize --robust none`) is timed, best of `--repeat` runs, and then GTSAM 4.3's Levenberg–Marquardt with default
//! parameters through `tools/reference/pgo/gtsam_lm.py` (the reference venv's python: `$LOOPD_REF_PYTHON`,
//! default `~/.venvs/loopd-ref/bin/python`). Prints one table: final error ½ Σ rᵀΩr of each, whether
//! loopd's is within 1e-6 relative of GTSAM's or below, iterations, times and the time ratio
//! loopd / GTSAM. Usage: `cargo bench -p loopd-geometry --bench g2o -- [--repeat N] [FILE ...]`.
//!
//! With `--outliers`, instead: each file (default smallGrid3D and sphere2500) with
//! 10 %, 30 %, 50 % and 70 % of its loop edges replaced by random false loops
//! (`loopd_geometry::synthetic::corrupt_loops`, extent the half-size of the solution's bounding box, seed 7),
//! solved with the odometry gate + Cauchy kernel + χ² gate (the server's treatment, `cauchy`), with
//! GNC-TLS (`gnc`), the odometry gate + GNC-TLS (`gate+gnc`) and PCM + GNC-TLS (`pcm+gnc`), or only
//! the methods named by `--methods a,b`: the largest
//! position difference to the outlier-free solution (the same graph without its false loops), the false loops flagged (rejected or
//! down-weighted) and the true loops flagged, and the time.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use loopd_geometry::g2o::{self, G2oGraph, Graph};
use loopd_geometry::pose_graph::{Robustness, half_chi2, optimize};
use loopd_geometry::synthetic::{corrupt_loops, half_extent, max_difference, without_edges};
use loopd_geometry::{EdgeKind, LoopStatus, PoseGraphParams, SE3};

struct Reference {
    final_error: f64,
    iterations: u64,
    time_s: f64,
}

fn gtsam(file: &Path, repeat: usize) -> Option<Reference> {
    let python = std::env::var("LOOPD_REF_PYTHON").unwrap_or_else(|_| {
        format!(
            "{}/.venvs/loopd-ref/bin/python",
            std::env::var("HOME").unwrap_or_default()
        )
    });
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/reference/pgo/gtsam_lm.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg("--repeat")
        .arg(repeat.to_string())
        .arg(file)
        .output()
        .map_err(|e| eprintln!("GTSAM reference not run ({python}: {e})"))
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "GTSAM reference failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| eprintln!("GTSAM reference printed no JSON line: {e}"))
        .ok()?;
    Some(Reference {
        final_error: v["final_error"].as_f64()?,
        iterations: v["iterations"].as_u64()?,
        time_s: v["time_s"].as_f64()?,
    })
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let outliers = args.iter().any(|a| a == "--outliers");
    let mut repeat = 1;
    let mut methods: Option<Vec<String>> = None;
    let mut files = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--outliers" {
            continue;
        } else if a == "--repeat" {
            repeat = it.next().and_then(|v| v.parse().ok()).expect("--repeat N");
        } else if a == "--methods" {
            let list = it.next().expect("--methods a,b");
            methods = Some(list.split(',').map(str::to_string).collect());
        } else {
            files.push(PathBuf::from(a));
        }
    }
    if files.is_empty() {
        let shared = std::env::var("LOOPD_SHARED").unwrap_or_else(|_| "../shared".into());
        let names: &[&str] = if outliers {
            &["smallGrid3D", "sphere2500"]
        } else {
            &["smallGrid3D", "parking-garage", "sphere2500", "torus3D"]
        };
        for name in names {
            files.push(
                Path::new(&shared)
                    .join("data/pgo_g2o")
                    .join(format!("{name}.g2o")),
            );
        }
    }
    if outliers {
        outlier_table(&files, methods.as_deref());
        return;
    }
    println!(
        "{:<16} {:>6} {:>6} {:>15} {:>15} {:>6} {:>6} {:>6} {:>9} {:>9} {:>7}",
        "file",
        "nodes",
        "edges",
        "loopd_error",
        "gtsam_error",
        "≤gtsam",
        "iters",
        "g_its",
        "loopd_s",
        "gtsam_s",
        "ratio"
    );
    for file in files {
        let text =
            std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let G2oGraph::Se3(g) =
            g2o::parse(&text).unwrap_or_else(|e| panic!("{}: {e}", file.display()))
        else {
            panic!("{}: not an SE(3) graph", file.display());
        };
        let mut best = f64::INFINITY;
        let mut result = None;
        for _ in 0..repeat {
            let t = Instant::now();
            let r =
                optimize(&g.poses, &g.edges, &PoseGraphParams::least_squares()).expect("optimize");
            best = best.min(t.elapsed().as_secs_f64());
            result = Some(r);
        }
        let r = result.expect("one run");
        let error = half_chi2(&r.poses, &g.edges);
        let name = file.file_stem().unwrap_or_default().to_string_lossy();
        let reference = gtsam(&file, repeat);
        let (g_err, g_it, g_t) = reference
            .as_ref()
            .map(|r| {
                (
                    format!("{:.6}", r.final_error),
                    r.iterations.to_string(),
                    format!("{:.3}", r.time_s),
                )
            })
            .unwrap_or(("-".into(), "-".into(), "-".into()));
        let ok = reference
            .as_ref()
            .map(|r| {
                if error <= r.final_error * (1.0 + 1e-6) {
                    "yes"
                } else {
                    "NO"
                }
            })
            .unwrap_or("-");
        let ratio = reference
            .as_ref()
            .map(|r| format!("{:.2}", best / r.time_s))
            .unwrap_or("-".into());
        println!(
            "{name:<16} {:>6} {:>6} {error:>15.6} {g_err:>15} {ok:>6} {:>6} {g_it:>6} {best:>9.3} {g_t:>9} {ratio:>7}",
            g.poses.len(),
            g.edges.len(),
            r.iterations
        );
    }
}

fn read_se3(file: &Path) -> Graph<SE3, 6> {
    let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    match g2o::parse(&text).unwrap_or_else(|e| panic!("{}: {e}", file.display())) {
        G2oGraph::Se3(g) => g,
        G2oGraph::Sim3(_) => panic!("{}: not an SE(3) graph", file.display()),
    }
}

fn outlier_table(files: &[PathBuf], methods: Option<&[String]>) {
    println!(
        "{:<16} {:>5} {:>7} {:>8} {:>12} {:>13} {:>12} {:>8}",
        "file", "false", "loops", "method", "max_diff_m", "false_flagged", "true_flagged", "time_s"
    );
    for file in files {
        let g = read_se3(file);
        let name = file.file_stem().unwrap_or_default().to_string_lossy();
        let solution = optimize(&g.poses, &g.edges, &PoseGraphParams::least_squares())
            .expect("clean solve")
            .poses;
        let extent = half_extent(&solution);
        for fraction in [0.1, 0.3, 0.5, 0.7] {
            let mut edges = g.edges.clone();
            let false_edges = corrupt_loops(&mut edges, g.poses.len(), fraction, extent, 7);
            let loops = edges.iter().filter(|e| e.kind == EdgeKind::Loop).count();
            // The outlier-free solution of this graph: its true edges only.
            let inliers = without_edges(&edges, &false_edges);
            let clean = optimize(&g.poses, &inliers, &PoseGraphParams::least_squares())
                .expect("outlier-free solve")
                .poses;
            for (method, r) in [
                ("cauchy", Robustness::Cauchy),
                ("gnc", Robustness::Gnc),
                ("gate+gnc", Robustness::GatedGnc),
                ("pcm+gnc", Robustness::PcmGnc),
            ] {
                if methods.is_some_and(|m| !m.iter().any(|x| x == method)) {
                    continue;
                }
                let t = Instant::now();
                let res = optimize(&g.poses, &edges, &PoseGraphParams::with_robustness(r, 6))
                    .expect("robust solve");
                let dt = t.elapsed().as_secs_f64();
                let flagged = |is_false: bool| {
                    res.loops
                        .iter()
                        .filter(|l| false_edges.binary_search(&l.edge).is_ok() == is_false)
                        .filter(|l| l.status != LoopStatus::Accepted)
                        .count()
                };
                println!(
                    "{name:<16} {:>4.0}% {loops:>7} {method:>8} {:>12.4e} {:>13} {:>12} {dt:>8.2}",
                    fraction * 100.0,
                    max_difference(&res.poses, &clean),
                    format!("{}/{}", flagged(true), false_edges.len()),
                    format!("{}/{}", flagged(false), loops - false_edges.len()),
                );
            }
        }
    }
}
