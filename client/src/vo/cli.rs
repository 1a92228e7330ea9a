//! `loopd-client vo`: odometry alone on a dataset, trajectory out in TUM format.

use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};

use super::config::VoConfig;

/// Arguments of `loopd-client vo`.
#[derive(Debug, clap::Args)]
pub struct VoArgs {
    /// Dataset folder (TUM RGB-D, EuRoC, KITTI odometry, or images + intrinsics.txt).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Output trajectory (TUM format, world_from_camera, dataset timestamps).
    #[arg(long)]
    pub out: PathBuf,
    /// Calibration file replacing the dataset's: `fx fy cx cy [k1 k2 p1 p2 [k3]]`.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Seed for patch selection and initial depths.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Predict each frame's rotation by the motion model alone, without the rotation prior
    /// (`vo::rotation_prior`); for comparisons.
    #[arg(long)]
    pub no_rotation_prior: bool,
    /// Weight of the bundle adjustment's prior on patch inverse depths
    /// (`VoConfig::depth_prior_weight`; default 10).
    #[arg(long)]
    pub depth_prior_weight: Option<f64>,
}

/// Run `loopd-client vo`.
pub fn run(args: VoArgs) -> anyhow::Result<()> {
    let mut cfg = VoConfig {
        seed: args.seed,
        rotation_prior: !args.no_rotation_prior,
        ..VoConfig::default()
    };
    if let Some(w) = args.depth_prior_weight {
        cfg.depth_prior_weight = w;
    }
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let start = std::time::Instant::now();
    let traj = super::run_dataset(
        &args.dataset,
        args.calib.as_deref(),
        &args.out,
        cfg,
        |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        },
    )?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "{} poses written to {} ({:.1} frames/s)",
        traj.len(),
        args.out.display(),
        traj.len() as f64 / secs.max(1e-9)
    );
    Ok(())
}
