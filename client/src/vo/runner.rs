//! Running the odometry on a [`Dataset`]: load, undistort, track, publish, write TUM output.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use super::config::VoConfig;
use super::correction::KeyframeCorrection;
use super::image::ImageF32;
use super::odometry::{FrameOutcome, Odometry};
use super::proximity::ProximityStats;
use crate::camera::{Camera, CameraError};
use crate::dataset::{self, Dataset, DatasetError};

/// Why odometry on a dataset failed.
#[derive(Debug, thiserror::Error)]
pub enum VoError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{path}: {source}")]
    Camera {
        path: PathBuf,
        #[source]
        source: CameraError,
    },
}

/// A keyframe ready to stream: it left the optimisation window, so odometry no longer moves it.
#[derive(Debug, Clone)]
pub struct KeyframeOut {
    /// Index in [`Dataset::frames`].
    pub frame_index: usize,
    pub timestamp_s: f64,
    /// The frame as an encoded image file (see [`Dataset::encoded_image`]).
    pub image: Vec<u8>,
    /// `world_from_camera` (odometry's world = first keyframe's camera, arbitrary scale).
    pub world_from_camera: Isometry3<f64>,
    /// Sparse depth: (u, v, inverse depth) with (u, v) in the *input image's* pixels (distorted,
    /// uncropped, as the image file is), inverse depth in 1/(odometry units).
    pub patches_uvd: Vec<[f64; 3]>,
}

/// Odometry bound to a dataset: [`VoRunner::step`] per frame, then [`VoRunner::finish`].
pub struct VoRunner {
    pub dataset: Dataset,
    pub camera: Camera,
    pub odometry: Odometry,
    next: usize,
}

impl VoRunner {
    pub fn new(dataset: Dataset, cfg: VoConfig) -> Result<Self, VoError> {
        let camera = Camera::new(&dataset.camera).map_err(|e| VoError::Camera {
            path: dataset.root.clone(),
            source: e,
        })?;
        let odometry = Odometry::new(cfg, camera.intrinsics, camera.width, camera.height);
        Ok(Self {
            dataset,
            camera,
            odometry,
            next: 0,
        })
    }

    /// Frames not yet processed (of those known: a live camera's keep coming).
    pub fn remaining(&self) -> usize {
        self.dataset.frames.len() - self.next
    }

    /// Load and track the next frame; `Ok(None)` when the sequence is done.
    pub fn step(&mut self) -> Result<Option<FrameOutcome>, VoError> {
        if self.next == self.dataset.frames.len() && self.dataset.is_live() {
            self.dataset.next_live_frame()?;
        }
        let Some(frame) = self.dataset.frames.get(self.next).cloned() else {
            return Ok(None);
        };
        self.next += 1;
        let gray = self.dataset.load_gray(&frame)?;
        let (img, valid): (ImageF32, Vec<bool>) =
            self.camera.prepare(&gray).map_err(|e| VoError::Camera {
                path: self.dataset.frame_label(&frame),
                source: e,
            })?;
        Ok(Some(self.odometry.track(
            frame.index,
            frame.timestamp_s,
            img,
            &valid,
        )))
    }

    /// Keyframes that became stable since the last call, in order.
    pub fn take_stable_keyframes(&mut self) -> Result<Vec<KeyframeOut>, VoError> {
        self.odometry
            .take_stable_keyframes()
            .into_iter()
            .map(|k| {
                Ok(KeyframeOut {
                    frame_index: k.frame_id,
                    timestamp_s: k.timestamp_s,
                    image: self
                        .dataset
                        .encoded_image(&self.dataset.frames[k.frame_id])?,
                    world_from_camera: k.world_from_camera.to_isometry(),
                    patches_uvd: k
                        .patches_uvd
                        .iter()
                        .map(|p| {
                            let (u, v) = self.camera.to_input_pixel(p[0], p[1]);
                            [u, v, p[2]]
                        })
                        .collect(),
                })
            })
            .collect()
    }

    /// Apply server corrections (see [`Odometry::apply_corrections`]).
    pub fn apply_corrections(&mut self, corrections: &[KeyframeCorrection]) -> usize {
        self.odometry.apply_corrections(corrections)
    }

    /// Final updates; every remaining keyframe becomes stable (collect them with
    /// [`VoRunner::take_stable_keyframes`]). Returns every frame's `(timestamp_s,
    /// world_from_camera)` in sequence order.
    pub fn finish(&mut self) -> Vec<(f64, Isometry3<f64>)> {
        self.odometry.finish();
        self.trajectory()
    }

    /// Current trajectory of all frames processed so far.
    pub fn trajectory(&self) -> Vec<(f64, Isometry3<f64>)> {
        self.odometry
            .trajectory()
            .into_iter()
            .map(|(id, p)| (self.dataset.frames[id].timestamp_s, p.to_isometry()))
            .collect()
    }
}

/// Every frame's `(timestamp_s, world_from_camera)`, in sequence order.
pub type Trajectory = Vec<(f64, Isometry3<f64>)>;

/// Run odometry over a whole dataset and write its TUM trajectory to `out`; `progress` is
/// called after each frame with (frames done, frames total). Returns the trajectory and what the
/// proximity loop closure did (`None` when it was off).
pub fn run_dataset(
    dataset_path: &Path,
    options: &dataset::OpenOptions,
    out: &Path,
    cfg: VoConfig,
    mut progress: impl FnMut(usize, usize),
) -> Result<(Trajectory, Option<ProximityStats>), VoError> {
    let ds = dataset::open_with(dataset_path, options)?;
    let proximity = cfg.proximity.enabled;
    let mut runner = VoRunner::new(ds, cfg)?;
    let mut done = 0;
    while runner.step()?.is_some() {
        done += 1;
        // A live camera's frames grow as they arrive.
        progress(done, runner.dataset.frames.len());
    }
    let traj = runner.finish();
    dataset::write_tum_trajectory(out, &traj)?;
    let stats = proximity.then(|| runner.odometry.proximity_stats());
    Ok((traj, stats))
}
