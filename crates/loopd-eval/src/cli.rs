//! `loopd eval ate|rpe|plot|loops`: the command-line front end (wired into the `loopd` binary).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};

use crate::associate::associate;
use crate::metrics::{
    Alignment, DeltaUnit, MetricResult, PairSelection, PoseRelation, ape_translation, rpe,
};
use crate::trajectory::{Trajectory, read_euroc_csv, read_kitti, read_tum};

/// File format pair, as evo's subcommands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Both files TUM.
    Tum,
    /// Both files KITTI (associated by row).
    Kitti,
    /// Reference EuRoC csv, estimate TUM.
    Euroc,
}

/// Inputs shared by every subcommand.
#[derive(Clone, Debug, Args)]
pub struct Inputs {
    /// Reference trajectory.
    #[arg(long = "ref")]
    pub reference: PathBuf,
    /// Estimated trajectory.
    #[arg(long)]
    pub est: PathBuf,
    /// File formats.
    #[arg(long, value_enum, default_value = "tum")]
    pub format: Format,
    /// Alignment of the estimate onto the reference.
    #[arg(long, value_enum, default_value = "none")]
    pub align: Alignment,
    /// Maximum timestamp difference for association (s).
    #[arg(long, default_value_t = 0.01)]
    pub t_max_diff: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `loopd eval rpe` arguments.
#[derive(Clone, Debug, Args)]
pub struct RpeArgs {
    /// Common inputs.
    #[command(flatten)]
    pub inputs: Inputs,
    /// Delta between the poses of a pair.
    #[arg(long, default_value_t = 1.0)]
    pub delta: f64,
    /// Unit of the delta: frames (`f`) or metres of reference path (`m`).
    #[arg(long, value_enum, default_value = "f")]
    pub delta_unit: DeltaUnit,
    /// Choose pose pairs on the reference instead of the estimate (evo's `--pairs_from_reference`).
    #[arg(long)]
    pub pairs_from_reference: bool,
    /// Every pose starts a pair (overlapping pairs `(i, i + delta)`), not only every delta-th
    /// (evo's `--all_pairs`).
    #[arg(long)]
    pub all_pairs: bool,
    /// With `--all-pairs` and metres: relative tolerance on a pair's path length (evo's
    /// `--delta_tol`).
    #[arg(long, default_value_t = 0.1)]
    pub delta_tol: f64,
    /// What to measure of each pair's relative error: translation (`trans_part`, trajectory
    /// units) or rotation angle (`angle_deg`, degrees), as evo's `--pose_relation`.
    #[arg(long, value_enum, default_value = "trans_part")]
    pub pose_relation: PoseRelation,
}

/// `loopd eval plot` arguments.
#[derive(Clone, Debug, Args)]
pub struct PlotArgs {
    /// Common inputs (the alignment is applied before plotting).
    #[command(flatten)]
    pub inputs: Inputs,
    /// Output file; `.png` or `.svg`.
    #[arg(long, short)]
    pub output: PathBuf,
    /// Figure title (default: the two file names and the alignment).
    #[arg(long)]
    pub title: Option<String>,
}

/// `loopd eval loops` arguments: judge the server's loops against ground truth (see
/// [`crate::loops`]).
#[derive(Clone, Debug, Args)]
pub struct LoopsArgs {
    /// Ground-truth trajectory, TUM (`world_from_camera`, metres).
    #[arg(long = "ref")]
    pub reference: PathBuf,
    /// The server's trajectory JSON (`GET /v1/sessions/{id}/trajectory`), for keyframe
    /// timestamps; repeat for the matched sessions of multi-session loops.
    #[arg(long, required = true)]
    pub trajectory: Vec<PathBuf>,
    /// The server's loops JSON (`GET /v1/sessions/{id}/loops`).
    #[arg(long)]
    pub loops: PathBuf,
    /// Metres per estimate unit (for monocular runs, the Sim(3) alignment scale of the ATE).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Maximum timestamp difference between a keyframe and its ground-truth pose (s).
    #[arg(long, default_value_t = 0.02)]
    pub t_max_diff: f64,
    /// Largest translation error of a true loop (m).
    #[arg(long, default_value_t = 0.10)]
    pub max_trans: f64,
    /// Largest rotation error of a true loop (degrees).
    #[arg(long, default_value_t = 10.0)]
    pub max_rot_deg: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `loopd eval <cmd>`.
#[derive(Clone, Debug, Subcommand)]
pub enum EvalCommand {
    /// Absolute pose error (translation), like `evo_ape`.
    Ate(Inputs),
    /// Relative pose error (translation or rotation angle), like `evo_rpe`.
    Rpe(RpeArgs),
    /// Plot the trajectories (top view and x/y/z over time).
    Plot(PlotArgs),
    /// Judge loop closures against ground truth: true and false loops.
    Loops(LoopsArgs),
}

/// Reads and associates a reference/estimate pair.
pub fn load_pair(inp: &Inputs) -> anyhow::Result<(Trajectory, Trajectory)> {
    let read = |p: &Path, f: fn(&Path) -> Result<Trajectory, crate::EvalError>| {
        f(p).with_context(|| format!("reading {}", p.display()))
    };
    let (r, e) = match inp.format {
        Format::Tum => (read(&inp.reference, read_tum)?, read(&inp.est, read_tum)?),
        Format::Kitti => (
            read(&inp.reference, read_kitti)?,
            read(&inp.est, read_kitti)?,
        ),
        Format::Euroc => (
            read(&inp.reference, read_euroc_csv)?,
            read(&inp.est, read_tum)?,
        ),
    };
    Ok(associate(&r, &e, inp.t_max_diff, 0.0)?)
}

fn print(name: &str, res: &MetricResult, json: bool) -> anyhow::Result<()> {
    if json {
        let v = serde_json::json!({
            "metric": name,
            "stats": res.stats,
            "num_pairs": res.num_pairs,
            "alignment_scale": res.alignment_scale,
            "alignment": res.alignment,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        let s = &res.stats;
        println!(
            "{name}, {} pairs, alignment scale {:.10}",
            res.num_pairs, res.alignment_scale
        );
        for (k, v) in [
            ("rmse", s.rmse),
            ("mean", s.mean),
            ("median", s.median),
            ("std", s.std),
            ("min", s.min),
            ("max", s.max),
            ("sse", s.sse),
        ] {
            println!("{k:>8}\t{v:.6}");
        }
    }
    Ok(())
}

/// Runs one `loopd eval` subcommand.
pub fn run(cmd: EvalCommand) -> anyhow::Result<()> {
    match cmd {
        EvalCommand::Ate(inp) => {
            let (r, e) = load_pair(&inp)?;
            let res = ape_translation(&r, &e, inp.align)?;
            print("APE (translation, m)", &res, inp.json)
        }
        EvalCommand::Rpe(a) => {
            let (r, e) = load_pair(&a.inputs)?;
            let res = rpe(
                &r,
                &e,
                a.inputs.align,
                PairSelection {
                    delta: a.delta,
                    unit: a.delta_unit,
                    all_pairs: a.all_pairs,
                    delta_tol: a.delta_tol,
                    from_reference: a.pairs_from_reference,
                },
                a.pose_relation,
            )?;
            let what = match a.pose_relation {
                PoseRelation::TransPart => "RPE (translation, m)",
                PoseRelation::AngleDeg => "RPE (rotation angle, deg)",
            };
            print(what, &res, a.inputs.json)
        }
        EvalCommand::Plot(a) => {
            let (r, e) = load_pair(&a.inputs)?;
            let (aligned, _) = crate::metrics::align(&r, &e, a.inputs.align)?;
            let name = |p: &Path| {
                p.file_name()
                    .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
            };
            let (ref_name, est_name) = (name(&a.inputs.reference), name(&a.inputs.est));
            let align = match a.inputs.align {
                crate::metrics::Alignment::None => "not aligned",
                crate::metrics::Alignment::Se3 => "SE(3)-aligned",
                crate::metrics::Alignment::Sim3 => "Sim(3)-aligned",
            };
            let text = crate::plot::PlotText {
                title: a
                    .title
                    .clone()
                    .unwrap_or_else(|| format!("{est_name} vs {ref_name} ({align})")),
                reference: format!("reference: {ref_name}"),
                estimate: format!("estimate: {est_name} ({align})"),
            };
            crate::plot::plot_trajectories(&r, &aligned, &text, &a.output)?;
            tracing::info!(output = %a.output.display(), "wrote plot");
            Ok(())
        }
        EvalCommand::Loops(a) => run_loops(&a),
    }
}

fn run_loops(a: &LoopsArgs) -> anyhow::Result<()> {
    if !(a.scale.is_finite() && a.scale > 0.0) {
        anyhow::bail!("--scale must be positive and finite, got {}", a.scale);
    }
    let gt =
        read_tum(&a.reference).with_context(|| format!("reading {}", a.reference.display()))?;
    let stamps = crate::loops::read_stamps(&a.trajectory)?;
    let loops = crate::loops::read_loops(&a.loops)?;
    let thr = crate::loops::LoopThresholds {
        scale: a.scale,
        t_max_diff: a.t_max_diff,
        max_trans_m: a.max_trans,
        max_rot_deg: a.max_rot_deg,
    };
    let rep = crate::loops::judge_loops(&gt, &stamps, &loops.loops, &thr);
    if a.json {
        println!("{}", serde_json::to_string(&rep)?);
    } else {
        print!("{}", crate::loops::format_table(&rep));
    }
    Ok(())
}
