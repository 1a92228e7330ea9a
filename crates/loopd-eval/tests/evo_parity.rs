//! Replays every evo result in `traj_eval_vectors/expected/expected_results.json` (evo 1.38.1)
//! and evo's stored KITTI 00 results (`res_files/*.zip`, an older evo, extracted by
//! `tools/reference/extract_evo_res_files.py` into `tests/fixtures/`), to relative error ≤ 1e-6
//! with exact pair counts.
//!
//! The shared data folder is found from `LOOPD_SHARED`, else by walking up from the crate
//! directory to a folder that has a `shared/data` child.

use std::path::{Path, PathBuf};

use loopd_eval::{
    Alignment, DeltaUnit, MetricResult, PairSelection, PoseRelation, Stats, ape_translation,
    associate, read_euroc_csv, read_kitti, read_tum, rpe,
};
use serde_json::Value;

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
            "no shared/data above {}; set LOOPD_SHARED",
            env!("CARGO_MANIFEST_DIR")
        );
    }
}

fn vectors() -> PathBuf {
    shared_dir().join("data/traj_eval_vectors")
}

fn close(name: &str, what: &str, got: f64, want: f64) {
    let rel = (got - want).abs() / want.abs().max(1e-300);
    assert!(
        rel <= 1e-6,
        "{name}: {what} = {got}, evo {want} (rel err {rel:e})"
    );
}

fn check_stats(name: &str, got: &Stats, want: &Value) {
    for (k, v) in [
        ("rmse", got.rmse),
        ("mean", got.mean),
        ("median", got.median),
        ("std", got.std),
        ("min", got.min),
        ("max", got.max),
        ("sse", got.sse),
    ] {
        close(name, k, v, want[k].as_f64().expect(k));
    }
}

/// Runs an `evo_ape`/`evo_rpe` command line (the subset used in the vectors).
fn run_evo_command(cmd: &str) -> Option<MetricResult> {
    let toks: Vec<&str> = cmd.split_whitespace().collect();
    let (tool, fmt, r, e) = (toks[0], toks[1], toks[2], toks[3]);
    let flags = &toks[4..];
    let flag_val = |f: &str| flags.iter().position(|t| *t == f).map(|k| flags[k + 1]);
    let relation = match flag_val("--pose_relation") {
        None | Some("trans_part") => PoseRelation::TransPart,
        Some("angle_deg") => PoseRelation::AngleDeg,
        Some(other) => panic!("pose relation {other} is not replayed"),
    };
    let align = if flags.contains(&"-as") {
        Alignment::Sim3
    } else if flags.contains(&"-a") {
        Alignment::Se3
    } else {
        Alignment::None
    };
    let base = vectors();
    let (rp, ep) = (base.join(r), base.join(e));
    let (rt, et) = match fmt {
        "tum" => (read_tum(&rp).unwrap(), read_tum(&ep).unwrap()),
        "kitti" => (read_kitti(&rp).unwrap(), read_kitti(&ep).unwrap()),
        "euroc" => (read_euroc_csv(&rp).unwrap(), read_tum(&ep).unwrap()),
        other => panic!("format {other}"),
    };
    let max_diff = flag_val("--t_max_diff").map_or(0.01, |v| v.parse().unwrap());
    let (rt, et) = associate(&rt, &et, max_diff, 0.0).unwrap();
    Some(match tool {
        "evo_ape" => ape_translation(&rt, &et, align).unwrap(),
        "evo_rpe" => {
            let delta: f64 = flag_val("--delta").map_or(1.0, |v| v.parse().unwrap());
            let unit = match flag_val("--delta_unit").unwrap_or("f") {
                "m" => DeltaUnit::Meters,
                _ => DeltaUnit::Frames,
            };
            let select = PairSelection {
                all_pairs: flags.contains(&"--all_pairs"),
                delta_tol: flag_val("--delta_tol").map_or(0.1, |v| v.parse().unwrap()),
                ..PairSelection::consecutive(delta, unit)
            };
            rpe(&rt, &et, align, select, relation).unwrap()
        }
        t => panic!("tool {t}"),
    })
}

#[test]
fn reproduces_every_expected_result_of_evo_1_38_1() {
    let text = std::fs::read_to_string(vectors().join("expected/expected_results.json")).unwrap();
    let json: Value = serde_json::from_str(&text).unwrap();
    let cases = json["computed_here_with_evo_1.38.1"].as_object().unwrap();
    let (mut ape, mut rpe, mut skipped) = (0, 0, Vec::new());
    for (name, case) in cases {
        let cmd = case["command"].as_str().unwrap();
        let Some(res) = run_evo_command(cmd) else {
            skipped.push(name.clone());
            continue;
        };
        assert_eq!(
            res.num_pairs as u64,
            case["num_pairs"].as_u64().unwrap(),
            "{name}: pair count"
        );
        check_stats(name, &res.stats, &case["stats"]);
        if let Some(s) = case["alignment_scale"].as_f64() {
            close(name, "scale", res.alignment_scale, s);
        }
        // Per-element errors, where evo saved them.
        if let Some(f) = case["error_array_file"].as_str() {
            let want: Vec<f64> = std::fs::read_to_string(vectors().join(f))
                .unwrap()
                .lines()
                .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
                .map(|l| l.trim().parse().unwrap())
                .collect();
            assert_eq!(want.len(), res.errors.len(), "{name}: error array length");
            for (k, (g, w)) in res.errors.iter().zip(&want).enumerate() {
                assert!(
                    (g - w).abs() <= 1e-6 * w.abs().max(1e-3),
                    "{name}[{k}]: {g} vs {w}"
                );
            }
        }
        if cmd.starts_with("evo_ape") {
            ape += 1
        } else {
            rpe += 1
        }
    }
    println!(
        "checked {ape} APE and {rpe} RPE cases (translation and rotation); skipped {skipped:?}"
    );
    assert!(ape >= 14, "only {ape} APE cases found");
    assert!(skipped.is_empty(), "not replayed: {skipped:?}");
    assert!(rpe >= 6, "only {rpe} RPE cases found");
}

#[test]
fn fr1_xyz_orb_kf_mono_sim3_alignment_matches_evo() {
    let b = vectors().join("evo_test_data");
    let (r, e) = associate(
        &read_tum(&b.join("freiburg1_xyz-groundtruth.txt")).unwrap(),
        &read_tum(&b.join("freiburg1_xyz-ORB_kf_mono.txt")).unwrap(),
        0.01,
        0.0,
    )
    .unwrap();
    let res = ape_translation(&r, &e, Alignment::Sim3).unwrap();
    close("fr1", "scale", res.alignment_scale, 1.1056223637370342);
    // evo prints rmse 0.009755 (6 decimals); the full value is checked in the test above.
    assert!(
        (res.stats.rmse - 0.009755).abs() < 5e-7,
        "rmse {}",
        res.stats.rmse
    );
    assert_eq!(res.num_pairs, 32);
    // evo's printed rotation (8 significant digits).
    let want_r = [
        [0.0317823, 0.73325918, -0.67920605],
        [0.99928379, -0.03727492, 0.00651844],
        [-0.02053764, -0.67892677, -0.73391869],
    ];
    for (i, row) in want_r.iter().enumerate() {
        for (j, want) in row.iter().enumerate() {
            let got = res.alignment[i][j] / res.alignment_scale;
            assert!((got - want).abs() < 1e-7, "R[{i}][{j}] {got}");
        }
    }
}

fn fixture() -> Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/evo_res_files_kitti00.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn reproduces_evo_stored_kitti00_results() {
    let fx = fixture();
    let b = vectors().join("evo_test_data");
    let gt = read_kitti(&b.join("KITTI_00_gt.txt")).unwrap();
    for (key, file) in [("orb", "KITTI_00_ORB.txt"), ("sptam", "KITTI_00_SPTAM.txt")] {
        let est = read_kitti(&b.join(file)).unwrap();
        let ape = ape_translation(&gt, &est, Alignment::Se3).unwrap();
        let want = &fx[format!("{key}_ape")];
        assert_eq!(ape.num_pairs as u64, want["num_pairs"].as_u64().unwrap());
        check_stats(key, &ape.stats, &want["stats"]);
        // RPE 10 m: the stored (older evo) result has one pair fewer — it did not start the
        // first pair at pose 0. evo 1.38.1 (what loopd matches) = stored result + that pair.
        let rpe = rpe(
            &gt,
            &est,
            Alignment::None,
            PairSelection::consecutive(10.0, DeltaUnit::Meters),
            PoseRelation::TransPart,
        )
        .unwrap();
        let want = &fx[format!("{key}_rpe")];
        let n_old = want["num_pairs"].as_u64().unwrap() as usize;
        assert_eq!(rpe.num_pairs, n_old + 1, "{key}: evo 1.38.1 pair count");
        check_stats(
            &format!("{key}_rpe(old)"),
            &Stats::from_errors(&rpe.errors[1..]),
            &want["stats"],
        );
    }
}

/// evo 1.38.1's `--all_pairs` (overlapping pairs by frames, and by path with `--delta_tol`),
/// recorded by `tools/reference/evo_all_pairs.py` on evo's test trajectories: same pair counts
/// and statistics.
#[test]
fn reproduces_evo_all_pairs_results() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/evo_all_pairs.json"),
    )
    .unwrap();
    let json: Value = serde_json::from_str(&text).unwrap();
    let cases = json["computed_with_evo_1.38.1_all_pairs"]
        .as_object()
        .unwrap();
    assert_eq!(cases.len(), 5);
    for (name, case) in cases {
        let cmd = case["command"].as_str().unwrap();
        assert!(cmd.contains("--all_pairs"), "{name}");
        let res = run_evo_command(cmd).expect("replayable");
        assert_eq!(
            res.num_pairs as u64,
            case["num_pairs"].as_u64().unwrap(),
            "{name}: pair count"
        );
        check_stats(name, &res.stats, &case["stats"]);
    }
}
