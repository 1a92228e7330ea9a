//! `loopd-client vo`: odometry alone on a dataset, trajectory out in TUM format.

use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};

use super::config::VoConfig;

/// Arguments of `loopd-client vo`.
#[derive(Debug, clap::Args)]
pub struct VoArgs {
    /// Dataset: a folder (TUM RGB-D, EuRoC, KITTI odometry, or images + intrinsics.txt) or a
    /// bag (ROS 1 .bag, rosbag2 folder / .db3 / .mcap, MCAP file), or a video (mp4, mkv, avi, mov,
    /// webm; with --calib).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Output trajectory (TUM format, world_from_camera, dataset timestamps).
    #[arg(long)]
    pub out: PathBuf,
    /// Calibration file replacing the dataset's: `fx fy cx cy [k1 k2 p1 p2 [k3]]`.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    #[command(flatten)]
    pub topics: crate::commands::topics::TopicArgs,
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
    /// Odometry alone: no proximity loop closure (`vo::proximity`).
    #[arg(long)]
    pub no_proximity: bool,
    /// Proximity loop closure: largest mean flow (full-res px) of an old keyframe's patches in a
    /// new frame for the two to be paired (`ProximityConfig::max_flow_px`; default 512).
    #[arg(long)]
    pub proximity_max_flow_px: Option<f64>,
    /// Proximity loop closure: keyframes between attempts (default 15).
    #[arg(long)]
    pub proximity_every: Option<usize>,
    /// Proximity loop closure: Gauss–Newton iterations of the global bundle adjustment
    /// (default 2).
    #[arg(long)]
    pub proximity_iterations: Option<usize>,
    /// Proximity loop closure: fewest tracked patches for a keyframe pair to be kept
    /// (default 12).
    #[arg(long)]
    pub proximity_min_tracked: Option<usize>,
    /// Proximity loop closure: also track the new frames' patches into the old keyframes
    /// (default: old patches into new frames only, as DPV-SLAM).
    #[arg(long)]
    pub proximity_both_ways: bool,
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
    cfg.proximity.enabled = !args.no_proximity;
    if let Some(f) = args.proximity_max_flow_px {
        cfg.proximity.max_flow_px = f;
    }
    if let Some(e) = args.proximity_every {
        cfg.proximity.every = e.max(1);
    }
    cfg.proximity.both_ways = args.proximity_both_ways;
    if let Some(m) = args.proximity_min_tracked {
        cfg.proximity.min_tracked = m;
    }
    if let Some(i) = args.proximity_iterations {
        cfg.proximity.iterations = i;
    }
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let start = std::time::Instant::now();
    let (traj, proximity) = super::run_dataset(
        &args.dataset,
        &crate::dataset::OpenOptions {
            calib: args.calib.clone(),
            topics: args.topics.choice(),
            max_frames: args.topics.max_frames,
            ..Default::default()
        },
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
    if let Some(p) = proximity {
        eprintln!(
            "proximity loop closure: {} attempts, {} keyframe pairs, {} loop edges, {} global \
             adjustments, {:.2} s",
            p.attempts, p.pairs, p.edges, p.global_adjustments, p.seconds
        );
    }
    Ok(())
}
