//! The `loopd eval` front end: argument parsing, every subcommand end to end, and plot files.

use clap::{Parser, Subcommand};
use loopd_eval::cli::{EvalCommand, run};

#[derive(Parser)]
struct Top {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    #[command(subcommand)]
    Eval(EvalCommand),
}

fn shared() -> std::path::PathBuf {
    let mut d = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf();
    if let Ok(p) = std::env::var("LOOPD_SHARED") {
        return p.into();
    }
    while !d.join("shared/data").is_dir() {
        assert!(d.pop(), "no shared/data found");
    }
    d.join("shared")
}

fn parse(args: &[&str]) -> EvalCommand {
    let Cmd::Eval(c) = Top::try_parse_from(args).expect("parse").cmd;
    c
}

#[test]
fn subcommands_parse_and_run() {
    let b = shared().join("data/traj_eval_vectors/evo_test_data");
    let r = b.join("freiburg1_xyz-groundtruth.txt");
    let e = b.join("freiburg1_xyz-ORB_kf_mono.txt");
    let (r, e) = (r.to_str().unwrap(), e.to_str().unwrap());
    let cmd = parse(&[
        "loopd",
        "eval",
        "ate",
        "--ref",
        r,
        "--est",
        e,
        "--format",
        "tum",
        "--align",
        "sim3",
        "--t-max-diff",
        "0.01",
        "--json",
    ]);
    run(cmd).expect("ate");
    let cmd = parse(&[
        "loopd",
        "eval",
        "rpe",
        "--ref",
        r,
        "--est",
        e,
        "--align",
        "sim3",
        "--delta",
        "1",
        "--delta-unit",
        "f",
    ]);
    run(cmd).expect("rpe");
    let dir = tempfile::tempdir().unwrap();
    for ext in ["png", "svg"] {
        let out = dir.path().join(format!("traj.{ext}"));
        let cmd = parse(&[
            "loopd",
            "eval",
            "plot",
            "--ref",
            r,
            "--est",
            e,
            "--align",
            "sim3",
            "--output",
            out.to_str().unwrap(),
        ]);
        run(cmd).expect("plot");
        let bytes = std::fs::read(&out).unwrap();
        match ext {
            "png" => assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n"),
            _ => {
                let s = String::from_utf8(bytes).unwrap();
                assert!(
                    s.contains("<svg") && s.matches("<polyline").count() >= 8,
                    "8 series expected"
                );
                // Axis labels, legend and title are drawn as text.
                for label in [
                    "x (m)",
                    "y (m)",
                    "z (m)",
                    "time (s)",
                    "reference: ",
                    "estimate: ",
                ] {
                    assert!(s.contains(label), "no '{label}' in the SVG");
                }
                assert!(s.contains("Sim(3)-aligned"), "title names the alignment");
            }
        }
    }
    // Bad input names the problem.
    let cmd = parse(&[
        "loopd",
        "eval",
        "ate",
        "--ref",
        "/nonexistent.txt",
        "--est",
        e,
    ]);
    let err = format!("{:#}", run(cmd).unwrap_err());
    assert!(err.contains("/nonexistent.txt"), "{err}");
    let bad = dir.path().join("x.jpg");
    let cmd = parse(&[
        "loopd",
        "eval",
        "plot",
        "--ref",
        r,
        "--est",
        e,
        "--output",
        bad.to_str().unwrap(),
    ]);
    assert!(format!("{:#}", run(cmd).unwrap_err()).contains(".png or .svg"));
}
