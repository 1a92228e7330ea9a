//! `loopd features …` subcommands (the lead wires [`FeaturesArgs`] into the `loopd` binary).
//!
//! `loopd features match IMG_A IMG_B [--features disk|xfeat] [--json] [--draw out.png]` runs
//! DISK (or XFeat) on both images and LightGlue (or LighterGlue) on the pair, and prints the
//! keypoint counts, the matches and their scores.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::Serialize;

use crate::draw::draw_matches;
use crate::{DetectorConfig, Device, Extractor, FeatureKind, LightGlueConfig, ModelsDir, RgbF32};

/// `loopd features`.
#[derive(Debug, Args)]
pub struct FeaturesArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: FeaturesCommand,
}

/// Subcommands of `loopd features`.
#[derive(Debug, Subcommand)]
pub enum FeaturesCommand {
    /// Detect keypoints in two images (DISK or XFeat) and match them (LightGlue or LighterGlue).
    Match(MatchArgs),
}

/// Compute device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DeviceChoice {
    /// burn's pure-Rust CPU backend.
    Cpu,
    /// burn's wgpu backend (needs the `wgpu` cargo feature).
    Wgpu,
}

/// `loopd features match`.
#[derive(Debug, Args)]
pub struct MatchArgs {
    /// First image (JPEG or PNG).
    pub image_a: PathBuf,
    /// Second image.
    pub image_b: PathBuf,
    /// Print the full result (keypoints, matches, scores) as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write a picture of both images side by side with the matches drawn as lines.
    #[arg(long, value_name = "OUT.png")]
    pub draw: Option<PathBuf>,
    /// Folder with the weights (default: $LOOPD_MODELS_DIR or ~/.cache/loopd/models).
    #[arg(long, env = "LOOPD_MODELS_DIR")]
    pub models_dir: Option<PathBuf>,
    /// Local features: DISK + LightGlue, or XFeat + LighterGlue.
    #[arg(long, value_enum, default_value_t = FeatureKind::Disk, env = "LOOPD_FEATURES")]
    pub features: FeatureKind,
    /// Maximum number of keypoints per image.
    #[arg(long, default_value_t = 2048)]
    pub max_keypoints: usize,
    /// NMS window (pixels; default 5; DPV-SLAM uses 15 for DISK).
    #[arg(long)]
    pub nms_window: Option<usize>,
    /// Keep keypoints whose detection value is above this (default: DISK 0 (a logit; DPV-SLAM
    /// uses 40), XFeat 0.05 (a probability)).
    #[arg(long)]
    pub score_threshold: Option<f32>,
    /// Minimum match score.
    #[arg(long, default_value_t = 0.1)]
    pub filter_threshold: f32,
    /// Compute device.
    #[arg(long, value_enum, default_value_t = DeviceChoice::Cpu)]
    pub device: DeviceChoice,
}

#[derive(Serialize)]
struct ImageReport<'a> {
    path: &'a Path,
    width: u32,
    height: u32,
    keypoints: &'a [[f32; 2]],
    scores: &'a [f32],
}

#[derive(Serialize)]
struct MatchReport<'a> {
    model: String,
    image_a: ImageReport<'a>,
    image_b: ImageReport<'a>,
    matches: &'a [[u32; 2]],
    match_scores: &'a [f32],
    layers_run: usize,
    seconds: f64,
}

/// Pick the burn device.
pub fn device(choice: DeviceChoice) -> anyhow::Result<Device> {
    match choice {
        DeviceChoice::Cpu => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        DeviceChoice::Wgpu => Ok(Device::wgpu(Default::default())),
        #[cfg(not(feature = "wgpu"))]
        DeviceChoice::Wgpu => anyhow::bail!(
            "this build has no wgpu backend: rebuild loopd-features with `--features wgpu`"
        ),
    }
}

/// Run `loopd features …`.
pub fn run(args: FeaturesArgs) -> anyhow::Result<()> {
    match args.command {
        FeaturesCommand::Match(m) => run_match(&m),
    }
}

fn run_match(args: &MatchArgs) -> anyhow::Result<()> {
    let device = device(args.device)?;
    let dir = ModelsDir::resolve(args.models_dir.as_deref());
    let kind = args.features;
    let extractor = Extractor::from_models_dir(kind, &dir, &device)?;
    let glue = kind.matcher(&dir, &device)?;
    let defaults = kind.detector_defaults();
    let config = DetectorConfig {
        max_keypoints: Some(args.max_keypoints),
        nms_window: args.nms_window.unwrap_or(defaults.nms_window),
        score_threshold: args.score_threshold.unwrap_or(defaults.score_threshold),
    };
    let glue_config = LightGlueConfig {
        filter_threshold: args.filter_threshold,
        ..kind.matcher_defaults()
    };
    let img_a = crate::image_input::open_rgb8(&args.image_a)?;
    let img_b = crate::image_input::open_rgb8(&args.image_b)?;
    let start = Instant::now();
    let fa = extractor
        .extract(&RgbF32::from_rgb8(&img_a), &config)
        .with_context(|| format!("{kind} on {}", args.image_a.display()))?;
    let fb = extractor
        .extract(&RgbF32::from_rgb8(&img_b), &config)
        .with_context(|| format!("{kind} on {}", args.image_b.display()))?;
    let matches = glue.match_features((&fa).into(), (&fb).into(), &glue_config)?;
    let seconds = start.elapsed().as_secs_f64();
    tracing::info!(
        keypoints_a = fa.len(),
        keypoints_b = fb.len(),
        matches = matches.pairs.len(),
        seconds,
        "matched"
    );
    if args.json {
        let report = MatchReport {
            model: fa.model.short(),
            image_a: ImageReport {
                path: &args.image_a,
                width: fa.image_width,
                height: fa.image_height,
                keypoints: &fa.keypoints,
                scores: &fa.scores,
            },
            image_b: ImageReport {
                path: &args.image_b,
                width: fb.image_width,
                height: fb.image_height,
                keypoints: &fb.keypoints,
                scores: &fb.scores,
            },
            matches: &matches.pairs,
            match_scores: &matches.scores,
            layers_run: matches.layers_run,
            seconds,
        };
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{}: {} keypoints", args.image_a.display(), fa.len());
        println!("{}: {} keypoints", args.image_b.display(), fb.len());
        println!(
            "{} matches after {} matcher layers ({seconds:.2} s)",
            matches.pairs.len(),
            matches.layers_run
        );
        for (p, s) in matches.pairs.iter().zip(&matches.scores) {
            let (ka, kb) = (fa.keypoints[p[0] as usize], fb.keypoints[p[1] as usize]);
            println!(
                "{:>5} ({:>6.1}, {:>6.1}) -> {:>5} ({:>6.1}, {:>6.1})  {s:.4}",
                p[0], ka[0], ka[1], p[1], kb[0], kb[1]
            );
        }
    }
    if let Some(out) = &args.draw {
        let lines: Vec<([f32; 2], [f32; 2], f32)> = matches
            .pairs
            .iter()
            .zip(&matches.scores)
            .map(|(p, &s)| (fa.keypoints[p[0] as usize], fb.keypoints[p[1] as usize], s))
            .collect();
        draw_matches(&img_a, &img_b, &lines)
            .save(out)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}
