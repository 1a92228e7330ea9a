//! `loopd-client stream`: send a dataset's frames with poses from a TUM trajectory file (or a
//! bag's pose topic) as keyframes, print what the server sends back, and write the server's
//! final trajectory.
//!
//! With `--drift-seed` the poses sent are corrupted by a seeded synthetic drift ([`DriftModel`],
//! applied to the poses in the order they are sent), so that the server's loop closure can be
//! measured on ground truth with a known odometry error; `--write-drifted` saves what was sent.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use loopd_proto::v1 as pb;
use nalgebra::Isometry3;
use tokio::sync::mpsc;

use super::pose_to_wire;
use crate::dataset::{self, Dataset};
use crate::drift::DriftModel;
use crate::link::stream::{LinkConfig, LinkEvent, LinkStats, Outgoing};
use crate::link::{self, LinkError};

/// Arguments of `loopd-client stream`.
#[derive(Debug, Clone, clap::Args)]
pub struct StreamArgs {
    /// gRPC address of the loopd server.
    #[arg(long, default_value = "http://127.0.0.1:50051", env = "LOOPD_SERVER")]
    pub server: String,
    /// TLS and token of a secured server.
    #[command(flatten)]
    pub connect: link::ConnectArgs,
    /// Dataset: a folder (TUM RGB-D, EuRoC, KITTI odometry, or images with intrinsics) or a bag
    /// (ROS 1 .bag, rosbag2 folder / .db3 / .mcap, MCAP file), or a video (mp4, mkv, avi, mov,
    /// webm; with --calib).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Calibration file overriding the dataset's (`fx fy cx cy [k1 k2 p1 p2 [k3]]`).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    #[command(flatten)]
    pub topics: super::topics::TopicArgs,
    /// Poses of the frames: a TUM trajectory (`timestamp tx ty tz qx qy qz qw`,
    /// world_from_camera). A bag may give them by its pose topic instead (--pose-topic).
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Largest gap between a frame's timestamp and its pose's, seconds.
    #[arg(long, default_value_t = 0.02)]
    pub max_pose_dt: f64,
    /// Send every N-th frame as a keyframe.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Send at most this many keyframes.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Session name (default: the dataset folder's name).
    #[arg(long)]
    pub name: Option<String>,
    /// Map to join (sessions of one map are matched against each other).
    #[arg(long)]
    pub map: Option<String>,
    /// The poses' noise per keyframe step, declared to the server when the session is created:
    /// `T,R,S` = translation σ in median keyframe steps, rotation σ in radians, log-scale σ;
    /// `server` (default) declares nothing and the server's `odometry_sigma` applies.
    #[arg(long, default_value = "server", value_parser = super::parse_odometry_noise)]
    pub odometry_noise: super::NoiseArg,
    /// Continue an existing session instead of creating one (resends are acknowledged again).
    #[arg(long)]
    pub session: Option<String>,
    /// Keyframes in flight before waiting for acknowledgements.
    #[arg(long, default_value_t = 16)]
    pub max_in_flight: usize,
    /// Give up when the server stays unreachable this many seconds.
    #[arg(long, default_value_t = 60)]
    pub reconnect_secs: u64,
    /// Write the server's final trajectory here (TUM format).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// No progress bar (for logs and scripts).
    #[arg(long)]
    pub quiet: bool,
    /// Corrupt the poses sent with a synthetic drift seeded with this (see `loopd_client::drift`).
    #[arg(long)]
    pub drift_seed: Option<u64>,
    /// Drift: rotation error per radian of rotation travelled, degrees per radian.
    #[arg(long, default_value_t = 2.0, requires = "drift_seed")]
    pub drift_rot_deg_per_rad: f64,
    /// Drift: rotation error per metre travelled, degrees per metre.
    #[arg(long, default_value_t = 1.0, requires = "drift_seed")]
    pub drift_rot_deg_per_m: f64,
    /// Drift: translation error as a fraction of the distance travelled.
    #[arg(long, default_value_t = 0.03, requires = "drift_seed")]
    pub drift_trans: f64,
    /// Drift: log-scale drift per metre travelled, 1/m.
    #[arg(long, default_value_t = 0.05, requires = "drift_seed")]
    pub drift_scale_per_m: f64,
    /// Write the poses as sent (drifted with `--drift-seed`) here, TUM format, frame timestamps.
    #[arg(long)]
    pub write_drifted: Option<PathBuf>,
    /// Send each keyframe's depth image (TUM RGB-D: `depth.txt` in the dataset folder, 16-bit
    /// PNG, 5000 units per metre; a bag: its depth topic, see --depth-topic), the nearest within
    /// `--max-pose-dt`. The server then lifts keypoints with it instead of triangulating.
    #[arg(long)]
    pub depth: bool,
}

impl StreamArgs {
    /// The drift model the flags ask for, `None` without `--drift-seed`.
    pub fn drift_model(&self) -> Option<DriftModel> {
        self.drift_seed.map(|seed| DriftModel {
            seed,
            rot_deg_per_m: self.drift_rot_deg_per_m,
            rot_deg_per_rad: self.drift_rot_deg_per_rad,
            trans_frac: self.drift_trans,
            scale_per_m: self.drift_scale_per_m,
        })
    }
}

/// The pose of the trajectory sample nearest to `t` within `max_dt`.
fn pose_at(poses: &[(f64, Isometry3<f64>)], t: f64, max_dt: f64) -> Option<Isometry3<f64>> {
    dataset::nearest_in_time(poses, t, max_dt, |(s, _)| *s).map(|(_, p)| *p)
}

fn pose_from_wire(p: &pb::Pose) -> Isometry3<f64> {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        p.qw, p.qx, p.qy, p.qz,
    ));
    Isometry3::from_parts(nalgebra::Translation3::new(p.tx, p.ty, p.tz), q)
}

/// Writes a server trajectory as TUM text.
pub fn write_trajectory(path: &Path, t: &pb::Trajectory) -> anyhow::Result<()> {
    let poses: Vec<(f64, Isometry3<f64>)> = t
        .poses
        .iter()
        .filter_map(|p| {
            p.world_from_camera
                .as_ref()
                .map(|w| (p.timestamp, pose_from_wire(w)))
        })
        .collect();
    dataset::write_tum_trajectory(path, &poses)
        .with_context(|| format!("writing {}", path.display()))
}

/// `depth.txt` of a TUM RGB-D folder: `(timestamp, path)` sorted by time.
fn read_tum_depth_index(dataset: &Path) -> anyhow::Result<Vec<(f64, PathBuf)>> {
    let list = dataset.join("depth.txt");
    let text = std::fs::read_to_string(&list).with_context(|| {
        format!(
            "--depth needs a TUM RGB-D folder with depth.txt; cannot read {}",
            list.display()
        )
    })?;
    let mut out = Vec::new();
    for (no, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let (Some(t), Some(p)) = (it.next(), it.next()) else {
            anyhow::bail!("{}:{}: expected `timestamp path`", list.display(), no + 1);
        };
        let t: f64 = t
            .parse()
            .with_context(|| format!("{}:{}: bad timestamp `{t}`", list.display(), no + 1))?;
        out.push((t, dataset.join(p)));
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

fn session_name(args: &StreamArgs) -> String {
    args.name.clone().unwrap_or_else(|| {
        args.dataset
            .canonicalize()
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "loopd-client".into())
    })
}

/// Runs the command.
pub fn run(args: StreamArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(run_async(args)).map(|_| ())
}

/// The command's work; returns the link totals.
pub async fn run_async(args: StreamArgs) -> anyhow::Result<LinkStats> {
    if args.every == 0 {
        anyhow::bail!("--every must be at least 1");
    }
    let ds: Dataset = dataset::open_with(
        &args.dataset,
        &dataset::OpenOptions {
            calib: args.calib.clone(),
            topics: args.topics.choice(),
            poses: args.poses.is_none(),
            depth: args.depth,
            depth_units_per_metre: Some(args.topics.depth_units),
            max_frames: args.topics.max_frames,
        },
    )?;
    if ds.is_live() {
        anyhow::bail!(
            "`stream` sends the poses of a file or bag, which a live camera has none of: use \
             `loopd-client run --dataset {}` (the client's odometry gives the poses)",
            args.dataset.display()
        );
    }
    let (mut poses, poses_from) = match (&args.poses, &ds.poses) {
        (Some(file), _) => (
            dataset::read_tum_trajectory(file)?,
            file.display().to_string(),
        ),
        (None, Some(track)) => (
            track.clone(),
            format!("{}'s pose topic", args.dataset.display()),
        ),
        (None, None) if ds.bag.is_some() => anyhow::bail!(
            "{} has no pose topic to stream with (none named, and not exactly one PoseStamped or \
             Odometry topic): pass --pose-topic, --tf-frames WORLD,CAMERA, or --poses FILE",
            args.dataset.display()
        ),
        (None, None) => anyhow::bail!(
            "--poses FILE is required: a TUM trajectory (world_from_camera) of {}",
            args.dataset.display()
        ),
    };
    poses.sort_by(|a, b| a.0.total_cmp(&b.0));
    let endpoint = link::Target::new(&args.server, &args.connect)?;
    let mut client = link::connect(&endpoint, Duration::from_secs(args.reconnect_secs)).await?;

    let session_id = match &args.session {
        Some(id) => {
            client
                .get_session(pb::GetSessionRequest {
                    session_id: id.clone(),
                })
                .await
                .map_err(LinkError::refused("GetSession"))?;
            id.clone()
        }
        None => {
            super::create_session(
                &mut client,
                &ds.camera,
                session_name(&args),
                args.map.clone(),
                args.odometry_noise.0,
            )
            .await?
            .id
        }
    };

    // Frames that get a pose, in order.
    let mut selected = Vec::new();
    let mut without_pose = 0usize;
    for f in ds.frames.iter().step_by(args.every) {
        match pose_at(&poses, f.timestamp_s, args.max_pose_dt) {
            Some(p) => selected.push((f.clone(), p)),
            None => without_pose += 1,
        }
        if args.limit.is_some_and(|l| selected.len() >= l) {
            break;
        }
    }
    if without_pose > 0 {
        eprintln!(
            "{without_pose} frames skipped: no pose within {} s in {poses_from}",
            args.max_pose_dt,
        );
    }
    if selected.is_empty() {
        anyhow::bail!(
            "no frame of {} has a pose in {poses_from} within {} s; check the trajectory's timestamps or raise --max-pose-dt",
            args.dataset.display(),
            args.max_pose_dt
        );
    }
    if let Some(model) = args.drift_model() {
        let truth: Vec<Isometry3<f64>> = selected.iter().map(|(_, p)| *p).collect();
        for ((_, p), d) in selected.iter_mut().zip(model.apply(&truth)) {
            *p = d;
        }
    }
    if let Some(path) = &args.write_drifted {
        let sent: Vec<(f64, Isometry3<f64>)> =
            selected.iter().map(|(f, p)| (f.timestamp_s, *p)).collect();
        dataset::write_tum_trajectory(path, &sent)
            .with_context(|| format!("writing {}", path.display()))?;
    }

    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(selected.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} acked ({per_sec}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );

    let (kf_tx, kf_rx) = mpsc::channel::<Outgoing>(args.max_in_flight);
    let (ev_tx, mut ev_rx) = mpsc::channel::<LinkEvent>(256);
    let link_config = LinkConfig {
        session_id: session_id.clone(),
        max_in_flight: args.max_in_flight.max(1),
        reconnect_deadline: Duration::from_secs(args.reconnect_secs),
    };
    let link_task = tokio::spawn(crate::link::stream::run(
        endpoint.clone(),
        link_config,
        kf_rx,
        ev_tx,
    ));

    let depth_index = if args.depth && ds.bag.is_none() {
        Some(read_tum_depth_index(&args.dataset)?)
    } else {
        None
    };
    let bag_depth = args.depth && ds.bag.is_some();
    let max_dt = args.max_pose_dt;
    let sid = session_id.clone();
    let ds = std::sync::Arc::new(ds);
    let producer = tokio::spawn(async move {
        for (f, pose) in selected {
            let depth = match &depth_index {
                None if bag_depth => {
                    ds.depth_png_near(f.timestamp_s, max_dt)?
                        .map(|(png, scale)| {
                            pb::keyframe::Depth::DepthImage(pb::DepthImage {
                                png,
                                scale: f64::from(scale),
                            })
                        })
                }
                Some(index) => {
                    let best = dataset::nearest_in_time(index, f.timestamp_s, max_dt, |(t, _)| *t);
                    match best {
                        Some((_, path)) => Some(pb::keyframe::Depth::DepthImage(pb::DepthImage {
                            png: tokio::fs::read(path)
                                .await
                                .with_context(|| format!("reading depth {}", path.display()))?,
                            scale: 5000.0,
                        })),
                        None => None,
                    }
                }
                None => None,
            };
            // Reading (and for bags decoding) a frame blocks: off the runtime's workers.
            let image = {
                let (ds, f) = (std::sync::Arc::clone(&ds), f.clone());
                tokio::task::spawn_blocking(move || ds.encoded_image(&f)).await??
            };
            let kf = pb::Keyframe {
                session_id: sid.clone(),
                keyframe_id: f.index as u64,
                timestamp: f.timestamp_s,
                image,
                world_from_camera: Some(pose_to_wire(&pose)),
                depth,
                applied_revision: 0,
            };
            if kf_tx.send(Outgoing::Keyframe(kf)).await.is_err() {
                break;
            }
        }
        Ok::<_, anyhow::Error>(())
    });

    while let Some(ev) = ev_rx.recv().await {
        match ev {
            LinkEvent::Acked { .. } => bar.inc(1),
            LinkEvent::Rejected {
                keyframe_id,
                code,
                message,
            } => {
                bar.inc(1);
                bar.println(format!(
                    "keyframe {keyframe_id} rejected (code {code}): {message}"
                ));
            }
            // This command sends no pose batches.
            LinkEvent::PosesRejected { .. } => {}
            LinkEvent::LoopClosed(l) => bar.println(format!(
                "loop closed: keyframe {} ↔ {}/{} ({} inliers, similarity {:.3})",
                l.query_keyframe_id,
                l.match_session_id,
                l.match_keyframe_id,
                l.inliers,
                l.similarity
            )),
            LinkEvent::TrajectoryUpdate(t) => bar.println(format!(
                "trajectory revision {} ({} keyframes)",
                t.revision,
                t.poses.len()
            )),
            LinkEvent::Reconnecting {
                reason,
                unacknowledged,
            } => bar.println(format!(
                "link dropped ({reason}); reconnecting, {unacknowledged} keyframes to resend"
            )),
        }
    }
    producer.await??;
    let stats = link_task.await??;
    bar.finish_and_clear();
    eprintln!(
        "{} keyframes acknowledged ({} as resends), {} rejected, {} reconnects",
        stats.acknowledged, stats.duplicates, stats.rejected, stats.reconnects
    );

    if let Some(out) = &args.out {
        let mut client = link::connect(&endpoint, Duration::from_secs(args.reconnect_secs)).await?;
        let t = super::fetch_trajectory(&mut client, &session_id).await?;
        write_trajectory(out, &t)?;
        eprintln!(
            "trajectory revision {} with {} keyframes written to {}",
            t.revision,
            t.poses.len(),
            out.display()
        );
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_lookup_takes_the_nearest_sample_within_the_gap() {
        let p = |x: f64| Isometry3::translation(x, 0.0, 0.0);
        let poses = vec![(1.0, p(1.0)), (2.0, p(2.0)), (3.0, p(3.0))];
        assert_eq!(pose_at(&poses, 2.004, 0.01).unwrap().translation.x, 2.0);
        assert_eq!(pose_at(&poses, 2.996, 0.01).unwrap().translation.x, 3.0);
        assert!(pose_at(&poses, 2.5, 0.01).is_none());
        assert!(pose_at(&poses, 0.0, 0.01).is_none());
        assert!(pose_at(&poses, 9.0, 0.01).is_none());
    }

    #[derive(clap::Parser)]
    struct Top {
        #[command(flatten)]
        args: StreamArgs,
    }

    fn parse(extra: &[&str]) -> Result<StreamArgs, clap::Error> {
        use clap::Parser;
        let base = ["stream", "--dataset", "d", "--poses", "p.txt"];
        Top::try_parse_from(base.iter().chain(extra)).map(|t| t.args)
    }

    #[test]
    fn drift_flags_parse_into_the_model() {
        assert_eq!(parse(&[]).unwrap().drift_model(), None);
        let m = parse(&["--drift-seed", "9"]).unwrap().drift_model();
        assert_eq!(
            m,
            Some(DriftModel::with_seed(9)),
            "flag defaults = model defaults"
        );
        let a = parse(&[
            "--drift-seed=3",
            "--drift-rot-deg-per-rad=0.5",
            "--drift-rot-deg-per-m=0.25",
            "--drift-trans=0.01",
            "--drift-scale-per-m=0.02",
            "--write-drifted=out.txt",
        ])
        .unwrap();
        let want = DriftModel {
            seed: 3,
            rot_deg_per_m: 0.25,
            rot_deg_per_rad: 0.5,
            trans_frac: 0.01,
            scale_per_m: 0.02,
        };
        assert_eq!(a.drift_model(), Some(want));
        assert_eq!(a.write_drifted.as_deref(), Some(Path::new("out.txt")));
        // Drift rates without a seed would silently do nothing: refused.
        assert!(parse(&["--drift-trans", "0.1"]).is_err());
        assert!(parse(&["--drift-seed", "x"]).is_err());
    }

    #[test]
    fn wire_pose_round_trips() {
        let q = nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
        let p = Isometry3::from_parts(nalgebra::Translation3::new(1.0, 2.0, 3.0), q);
        let back = pose_from_wire(&pose_to_wire(&p));
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-12);
    }
}
