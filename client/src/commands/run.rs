//! `loopd-client run`: DPVO-style odometry on a dataset, streaming each keyframe (with its sparse
//! patch depths) to a loopd server once it leaves the optimisation window, and applying every
//! trajectory correction the server sends back to the odometry state while it keeps tracking.

use std::path::PathBuf;
use std::sync::mpsc as std_mpsc;
use std::time::Duration;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use loopd_geometry::SE3;
use loopd_proto::v1 as pb;
use tokio::sync::mpsc;

use crate::dataset;
use crate::link;
use crate::link::stream::{LinkConfig, LinkEvent, Outgoing};
use crate::vo::VoConfig;
use crate::vo::correction::KeyframeCorrection;
use crate::vo::runner::{KeyframeOut, VoRunner};

/// `--odometry-noise` of `loopd-client run`, this odometry's noise per keyframe step on TUM
/// fr1_rpy. Translation 1.3 median steps: `tools/odometry-noise.py` on its keyframes gives
/// 1.2–2.5 over client seeds 0–4. Rotation 0.025 rad: an earlier total-angle estimate; the tool's
/// per-axis estimate is 0.013–0.019, and the server's ATE on fr1_rpy is the same within 0.3 mm
/// with either. Log-scale 0.01: not observable there, so the server's default.
pub const DEFAULT_ODOMETRY_NOISE: &str = "1.3,0.025,0.01";

/// Arguments of `loopd-client run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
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
    /// Seed of the odometry's patch selection.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Session name (default: the dataset folder's name).
    #[arg(long)]
    pub name: Option<String>,
    /// Map to join.
    #[arg(long)]
    pub map: Option<String>,
    /// Keyframes in flight before waiting for acknowledgements.
    #[arg(long, default_value_t = 16)]
    pub max_in_flight: usize,
    /// Give up when the server stays unreachable this many seconds.
    #[arg(long, default_value_t = 60)]
    pub reconnect_secs: u64,
    /// Write the trajectory of every frame (after corrections) here, TUM format.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// After the last keyframe is acknowledged, wait up to this many seconds for the server's
    /// pipeline to finish (every queryable keyframe queried, no optimisation pending) and apply its final
    /// trajectory revision before writing `--out`; 0 writes the odometry's trajectory at once,
    /// without the loops the server closes after the stream ends.
    #[arg(long, default_value_t = 600)]
    pub settle_secs: u64,
    /// The odometry's noise per keyframe step, declared to the server when the session is
    /// created: `T,R,S` = translation σ in median keyframe steps, rotation σ in radians,
    /// log-scale σ; `server` declares nothing (the server's `odometry_sigma` applies). The
    /// default is this odometry's own on TUM fr1_rpy (measured with tools/odometry-noise.py): its steps
    /// are about as uncertain as they are long.
    #[arg(long, default_value = DEFAULT_ODOMETRY_NOISE, value_parser = super::parse_odometry_noise)]
    pub odometry_noise: super::NoiseArg,
    /// Odometry without its proximity loop closure (`vo::proximity`): the server's loops are
    /// then the only ones.
    #[arg(long)]
    pub no_proximity: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn keyframe_message(
    session_id: &str,
    k: &KeyframeOut,
    width: u32,
    height: u32,
    applied_revision: u64,
) -> anyhow::Result<pb::Keyframe> {
    let image = k.image.clone();
    // Only points the server accepts: inside the image, positive finite inverse depth.
    let points = k
        .patches_uvd
        .iter()
        .filter(|p| {
            p.iter().all(|v| v.is_finite())
                && p[2] > 0.0
                && p[0] >= -0.5
                && p[1] >= -0.5
                && p[0] <= width as f64 - 0.5
                && p[1] <= height as f64 - 0.5
        })
        .map(|p| pb::DepthPoint {
            u: p[0] as f32,
            v: p[1] as f32,
            inverse_depth: p[2] as f32,
        })
        .collect();
    Ok(pb::Keyframe {
        session_id: session_id.to_string(),
        keyframe_id: k.frame_index as u64,
        timestamp: k.timestamp_s,
        image,
        world_from_camera: Some(super::pose_to_wire(&k.world_from_camera)),
        depth: Some(pb::keyframe::Depth::SparseDepth(pb::SparseDepth { points })),
        applied_revision,
    })
}

/// What the server was told of keyframe poses, and the pose batches that keep it up to date.
///
/// The proximity loop closure's global bundle adjustment moves keyframes already sent. Unless
/// the server hears of it, its pose graph keeps the poses from before, and a loop that both the
/// adjustment and the server close is applied twice: once by the adjustment, once by the
/// server's correction on top. After every global adjustment the client therefore sends the
/// current pose of every keyframe it sent whose pose changed, in one `PoseBatch`, with the
/// revision it had applied and the scale it had applied to each keyframe; the server's
/// odometry edges then are the adjusted odometry (loopd's `loops::graph`), and its next
/// correction starts from these poses.
#[derive(Debug, Default)]
struct Told {
    /// Per keyframe id, the `world_from_camera` last sent or updated.
    poses: std::collections::HashMap<u64, SE3>,
    /// Global adjustments seen.
    adjustments: usize,
    /// Id of the last batch.
    batch_id: u64,
}

/// Whether two poses differ by more than rounding.
fn moved(a: &SE3, b: &SE3) -> bool {
    (a.translation - b.translation).norm() > 1e-12 || a.rotation.angle_to(&b.rotation) > 1e-12
}

impl Told {
    /// The pose batch after a global adjustment the server has not heard of, if any pose moved;
    /// the poses it holds become the references of the next corrections.
    fn batch(
        &mut self,
        session_id: &str,
        runner: &VoRunner,
        applied: &mut Applied,
    ) -> Option<pb::PoseBatch> {
        let adjustments = runner.odometry.proximity_stats().global_adjustments;
        if adjustments == self.adjustments {
            return None;
        }
        self.adjustments = adjustments;
        let mut poses = Vec::new();
        for (frame_id, w) in runner.odometry.keyframe_poses() {
            let id = frame_id as u64;
            let Some(old) = self.poses.get_mut(&id) else {
                continue; // not sent yet: it goes out with its current pose
            };
            if !moved(old, &w) {
                continue;
            }
            *old = w;
            applied.reference.insert(id, w);
            poses.push(pb::PoseUpdate {
                session_id: String::new(),
                keyframe_id: id,
                world_from_camera: Some(super::pose_to_wire(&w.to_isometry())),
                applied_revision: applied.revision,
                scale: applied.scales.get(&id).copied().unwrap_or(1.0),
            });
        }
        if poses.is_empty() {
            return None;
        }
        self.batch_id += 1;
        Some(pb::PoseBatch {
            session_id: session_id.to_string(),
            batch_id: self.batch_id,
            poses,
        })
    }
}

/// What the odometry has applied of the server's trajectory revisions.
#[derive(Debug, Default)]
struct Applied {
    /// The newest revision applied (0: none).
    revision: u64,
    /// Per keyframe id, the absolute server scale last applied.
    scales: std::collections::HashMap<u64, f64>,
    /// Per keyframe id, the `world_from_camera` the next server correction starts from: the pose
    /// sent, then the server's pose last applied.
    reference: std::collections::HashMap<u64, SE3>,
}

impl Applied {
    /// Applies revision `t` unless a newer one has been applied already.
    fn apply(&mut self, runner: &mut VoRunner, t: &pb::Trajectory) {
        if t.revision <= self.revision {
            return;
        }
        runner.apply_corrections(&corrections(t, &mut self.scales, &mut self.reference));
        self.revision = t.revision;
    }
}

/// Server poses of a trajectory revision as odometry corrections.
///
/// The server's scale of a keyframe is absolute (relative to the units the keyframe was first
/// sent in); the odometry has already applied the scale of earlier revisions, so the scale handed
/// to it is the ratio to the last one applied (`applied`, updated here). Each correction starts
/// from the keyframe's `reference` pose (the pose sent, or the server's pose last applied;
/// updated here), so that what the odometry changed since is kept.
fn corrections(
    t: &pb::Trajectory,
    applied: &mut std::collections::HashMap<u64, f64>,
    reference: &mut std::collections::HashMap<u64, SE3>,
) -> Vec<KeyframeCorrection> {
    t.poses
        .iter()
        .filter_map(|p| {
            let w = p.world_from_camera.as_ref()?;
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                w.qw, w.qx, w.qy, w.qz,
            ));
            let world_from_camera = SE3::from_parts(q, nalgebra::Vector3::new(w.tx, w.ty, w.tz));
            Some(KeyframeCorrection {
                frame_id: p.keyframe_id as usize,
                world_from_camera,
                reference: reference.insert(p.keyframe_id, world_from_camera),
                scale: {
                    let s = if p.scale > 0.0 { p.scale } else { 1.0 };
                    let before = applied.insert(p.keyframe_id, s).unwrap_or(1.0);
                    s / before
                },
            })
        })
        .collect()
}

/// Polls the server until the session's pipeline is idle, or `deadline` passes (`None`). Called
/// after every keyframe is acknowledged: the server queues a keyframe's work before its
/// acknowledgement, so idle then means every queryable keyframe was queried (the newest
/// `query_delay` never are) and no optimisation is pending.
async fn settle(
    client: &mut link::Client,
    session_id: &str,
    deadline: Duration,
    quiet: bool,
) -> anyhow::Result<Option<pb::PipelineStatus>> {
    let start = std::time::Instant::now();
    let spinner = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    spinner.enable_steady_tick(Duration::from_millis(200));
    let result = loop {
        let status = client
            .get_pipeline_status(pb::GetPipelineStatusRequest {
                session_id: session_id.to_string(),
            })
            .await
            .map_err(link::LinkError::refused("GetPipelineStatus"))?
            .into_inner();
        if status.idle {
            break Some(status);
        }
        if start.elapsed() >= deadline {
            break None;
        }
        spinner.set_message(format!(
            "waiting for the server's pipeline: {}/{} keyframes queried, {} verifications, \
             {} loops, revision {}",
            status.queried,
            status.keyframes,
            status.verifications,
            status.loops_accepted,
            status.revision
        ));
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    spinner.finish_and_clear();
    Ok(result)
}

/// Runs the command.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.block_on(run_async(args))
}

async fn run_async(args: RunArgs) -> anyhow::Result<()> {
    let ds = dataset::open_with(
        &args.dataset,
        &dataset::OpenOptions {
            calib: args.calib.clone(),
            topics: args.topics.choice(),
            max_frames: args.topics.max_frames,
            ..Default::default()
        },
    )?;
    let endpoint = link::Target::new(&args.server, &args.connect)?;
    let mut client = link::connect(&endpoint, Duration::from_secs(args.reconnect_secs)).await?;
    let c = &ds.camera;
    let (width, height) = (c.width, c.height);
    let name = args.name.clone().unwrap_or_else(|| {
        ds.root
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "loopd-client".into())
    });
    let session = super::create_session(
        &mut client,
        c,
        name,
        args.map.clone(),
        args.odometry_noise.0,
    )
    .await?;

    let frames = ds.frames.len() as u64;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else if ds.is_live() {
        ProgressBar::new_spinner()
    } else {
        ProgressBar::new(frames)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} frames ({per_sec}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );

    let (kf_tx, kf_rx) = mpsc::channel::<Outgoing>(args.max_in_flight.max(1));
    let (ev_tx, mut ev_rx) = mpsc::channel::<LinkEvent>(256);
    let (corr_tx, corr_rx) = std_mpsc::channel::<pb::Trajectory>();
    let config = LinkConfig {
        session_id: session.id.clone(),
        max_in_flight: args.max_in_flight.max(1),
        reconnect_deadline: Duration::from_secs(args.reconnect_secs),
    };
    let link_task = tokio::spawn(link::stream::run(endpoint, config, kf_rx, ev_tx));

    // The odometry runs on its own thread; keyframes go out through the link, corrections come in.
    let sid = session.id.clone();
    let vo_bar = bar.clone();
    let mut vo_config = VoConfig {
        seed: args.seed,
        ..VoConfig::default()
    };
    vo_config.proximity.enabled = !args.no_proximity;
    let vo = std::thread::spawn(move || -> anyhow::Result<(VoRunner, Applied)> {
        let mut runner = VoRunner::new(ds, vo_config)?;
        let mut applied = Applied::default();
        let mut told = Told::default();
        let send =
            |runner: &mut VoRunner, applied: &mut Applied, told: &mut Told| -> anyhow::Result<()> {
                // Poses the last global adjustment moved, then the keyframes that became stable
                // (already with their adjusted poses).
                if let Some(batch) = told.batch(&sid, runner, applied)
                    && kf_tx.blocking_send(Outgoing::Poses(batch)).is_err()
                {
                    anyhow::bail!("the link to the server closed");
                }
                for k in runner.take_stable_keyframes()? {
                    let message = keyframe_message(&sid, &k, width, height, applied.revision)?;
                    let w = k.world_from_camera;
                    let w = SE3::from_parts(w.rotation, w.translation.vector);
                    applied.reference.insert(k.frame_index as u64, w);
                    told.poses.insert(k.frame_index as u64, w);
                    if kf_tx.blocking_send(Outgoing::Keyframe(message)).is_err() {
                        anyhow::bail!("the link to the server closed");
                    }
                }
                Ok(())
            };
        while runner.step()?.is_some() {
            while let Ok(t) = corr_rx.try_recv() {
                applied.apply(&mut runner, &t);
            }
            send(&mut runner, &mut applied, &mut told)?;
            vo_bar.inc(1);
        }
        runner.finish();
        // Revisions that arrived during the last frames move the keyframes before they go out.
        while let Ok(t) = corr_rx.try_recv() {
            applied.apply(&mut runner, &t);
        }
        send(&mut runner, &mut applied, &mut told)?;
        Ok((runner, applied))
    });

    // The newest revision streamed: it may arrive after the odometry thread stopped listening.
    let mut latest: Option<pb::Trajectory> = None;
    while let Some(ev) = ev_rx.recv().await {
        match ev {
            LinkEvent::Acked { .. } => {}
            LinkEvent::Rejected {
                keyframe_id,
                code,
                message,
            } => bar.println(format!(
                "keyframe {keyframe_id} rejected (code {code}): {message}"
            )),
            LinkEvent::PosesRejected {
                batch_id,
                code,
                message,
            } => bar.println(format!(
                "pose batch {batch_id} rejected (code {code}): {message}"
            )),
            LinkEvent::LoopClosed(l) => bar.println(format!(
                "loop closed: keyframe {} ↔ {}/{} ({} inliers)",
                l.query_keyframe_id, l.match_session_id, l.match_keyframe_id, l.inliers
            )),
            LinkEvent::TrajectoryUpdate(t) => {
                bar.println(format!(
                    "trajectory revision {}: applying {} corrected poses",
                    t.revision,
                    t.poses.len()
                ));
                let _ = corr_tx.send(t.clone());
                latest = Some(t);
            }
            LinkEvent::Reconnecting {
                reason,
                unacknowledged,
            } => bar.println(format!(
                "link dropped ({reason}); reconnecting, {unacknowledged} keyframes to resend"
            )),
        }
    }
    let (mut runner, mut applied) = vo
        .join()
        .map_err(|_| anyhow::anyhow!("the odometry thread panicked"))??;
    let stats = link_task.await??;
    bar.finish_and_clear();
    if let Some(t) = &latest {
        applied.apply(&mut runner, t);
    }
    if args.settle_secs > 0 {
        let deadline = Duration::from_secs(args.settle_secs);
        match settle(&mut client, &session.id, deadline, args.quiet).await? {
            Some(status) => {
                let t = super::fetch_trajectory(&mut client, &session.id).await?;
                if t.revision > applied.revision {
                    eprintln!(
                        "final trajectory revision {} ({} loops accepted): applying {} corrected poses",
                        t.revision,
                        status.loops_accepted,
                        t.poses.len()
                    );
                    applied.apply(&mut runner, &t);
                }
            }
            None => eprintln!(
                "the server's pipeline was still busy after {} s (raise --settle-secs); \
                 the trajectory has the corrections of revision {} only",
                args.settle_secs, applied.revision
            ),
        }
    }
    let trajectory = runner.trajectory();
    eprintln!(
        "{} frames tracked; {} keyframes acknowledged, {} rejected, {} reconnects; \
         {} pose batches after global adjustments acknowledged, {} rejected",
        trajectory.len(),
        stats.acknowledged,
        stats.rejected,
        stats.reconnects,
        stats.pose_batches,
        stats.pose_batches_rejected
    );
    if let Some(out) = &args.out {
        dataset::write_tum_trajectory(out, &trajectory)
            .with_context(|| format!("writing {}", out.display()))?;
        eprintln!(
            "trajectory of {} frames written to {}",
            trajectory.len(),
            out.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn revision(revision: u64, scales: &[(u64, f64)]) -> pb::Trajectory {
        pb::Trajectory {
            session_id: "s".into(),
            revision,
            poses: scales
                .iter()
                .map(|&(keyframe_id, scale)| pb::KeyframePose {
                    keyframe_id,
                    world_from_camera: Some(pb::Pose {
                        qw: 1.0,
                        ..Default::default()
                    }),
                    scale,
                    ..Default::default()
                })
                .collect(),
        }
    }

    /// The server's scales are absolute; the odometry has applied earlier ones, so each revision
    /// hands over the ratio to the last applied: 2, then 2 again (ratio 1), then 3 (ratio 1.5),
    /// and a keyframe seen for the first time gets its absolute scale.
    #[test]
    fn corrections_hand_over_the_ratio_to_the_scale_already_applied() {
        let mut applied = std::collections::HashMap::new();
        let s = |t: &pb::Trajectory, a: &mut std::collections::HashMap<u64, f64>| {
            corrections(t, a, &mut Default::default())
                .iter()
                .map(|c| (c.frame_id, c.scale))
                .collect::<Vec<_>>()
        };
        assert_eq!(s(&revision(1, &[(4, 2.0)]), &mut applied), vec![(4, 2.0)]);
        assert_eq!(s(&revision(2, &[(4, 2.0)]), &mut applied), vec![(4, 1.0)]);
        assert_eq!(
            s(&revision(3, &[(4, 3.0), (9, 0.5)]), &mut applied),
            vec![(4, 1.5), (9, 0.5)]
        );
        // Scale 0 (unset) reads as the absolute scale 1: back from 0.5 is a ratio of 2.
        assert_eq!(s(&revision(4, &[(9, 0.0)]), &mut applied), vec![(9, 2.0)]);
    }
}
