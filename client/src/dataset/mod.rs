//! Image-sequence datasets (TUM RGB-D, EuRoC, KITTI odometry, plain folders) and their calibration.
//!
//! [`open`] autodetects the layout of a dataset folder, reads its frame list (timestamps in
//! seconds, image paths) and its pinhole + OpenCV radial-tangential calibration. Every failure is a
//! [`DatasetError`] that names the file and what is wrong with it.
//!
//! Layouts, checked in this order:
//! - **TUM RGB-D**: `rgb.txt` (`timestamp filename` lines, `#` comments). Calibration from
//!   `camera.txt` (key-value lines `fx 517.3`), from `--calib`, or, when neither exists, the
//!   published TUM calibration chosen by a `freiburg1|2|3` / `fr1|2|3` folder name.
//! - **EuRoC**: `mav0/cam0/data.csv` (`timestamp_ns,filename`), images in `mav0/cam0/data/`,
//!   calibration from `mav0/cam0/sensor.yaml` (`intrinsics`, `distortion_coefficients`,
//!   `resolution`). The folder may be the sequence folder or `mav0` itself.
//! - **KITTI odometry**: `image_0/` (or `image_2/`), `calib.txt` (`P0:`/`P2:` 3×4 projection),
//!   `times.txt` (seconds, one per frame).
//! - **Folder**: image files (`png`, `jpg`, `jpeg`) sorted by name, intrinsics from
//!   `intrinsics.txt` / `camera.txt` or `--calib`. Timestamps are the file stems when they all
//!   parse as increasing numbers (seconds), else the frame index.
//!
//! A `--calib` override is either a DPVO-style one-line file `fx fy cx cy [k1 k2 p1 p2 [k3]]` or
//! a key-value file like TUM's `camera.txt`; it replaces the layout's own calibration.

mod calib;
mod euroc;
mod folder;
mod kitti;
pub mod trajectory;
mod tum;

pub use calib::{CameraCalibration, parse_calibration_text};
pub use trajectory::{read_tum_trajectory, write_tum_trajectory};

use std::path::{Path, PathBuf};

/// Which on-disk layout a [`Dataset`] was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetKind {
    /// TUM RGB-D (`rgb.txt`).
    Tum,
    /// EuRoC MAV (`mav0/cam0`).
    Euroc,
    /// KITTI odometry (`image_0|image_2`, `calib.txt`, `times.txt`).
    Kitti,
    /// A plain folder of images with an intrinsics file.
    Folder,
}

/// One frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRef {
    /// Position in [`Dataset::frames`] (0-based).
    pub index: usize,
    /// Capture time in seconds, as the dataset gives it (EuRoC nanoseconds are divided by 1e9).
    pub timestamp_s: f64,
    /// Absolute or root-relative path of the image file.
    pub image_path: PathBuf,
}

/// An opened image sequence.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub kind: DatasetKind,
    /// The folder the frame list was read from.
    pub root: PathBuf,
    /// Calibration of the (distorted) input images.
    pub camera: CameraCalibration,
    /// Frames in capture order, timestamps strictly increasing.
    pub frames: Vec<FrameRef>,
}

/// Why a dataset could not be opened or a frame read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: not a calibration file: {message}")]
    Calibration { path: PathBuf, message: String },
    #[error("{path}: not a dataset folder: {message}")]
    WrongLayout { path: PathBuf, message: String },
    #[error("{path}: frame {index} is missing (listed in {listed_in})")]
    MissingFrame {
        path: PathBuf,
        index: usize,
        listed_in: PathBuf,
    },
    #[error("{path}: corrupt or unreadable image: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: image is {found_w}x{found_h}, the calibration says {want_w}x{want_h}")]
    ImageSize {
        path: PathBuf,
        found_w: u32,
        found_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("{path}: no frames")]
    Empty { path: PathBuf },
}

impl DatasetError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn parse(path: &Path, line: usize, message: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }
}

pub(crate) fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))
}

/// Open the dataset at `path` (autodetecting its layout), optionally replacing its calibration by
/// the file `calib_override` (DPVO one-line or key-value format).
///
/// Checks that every listed frame file exists; image contents are decoded lazily by
/// [`Dataset::load_image`]. When the calibration does not give the image size, it is read from the
/// first frame's header.
pub fn open(path: &Path, calib_override: Option<&Path>) -> Result<Dataset, DatasetError> {
    let meta = std::fs::metadata(path).map_err(|e| DatasetError::io(path, e))?;
    if !meta.is_dir() {
        return Err(DatasetError::WrongLayout {
            path: path.to_path_buf(),
            message: "expected a folder, found a file".into(),
        });
    }
    let override_calib = calib_override
        .map(calib::read_calibration_file)
        .transpose()?;
    let mut ds = if path.join("rgb.txt").is_file() {
        tum::open(path, override_calib.as_ref())?
    } else if let Some(cam0) = euroc::find_cam0(path) {
        euroc::open(&cam0, override_calib.as_ref())?
    } else if kitti::looks_like(path) {
        kitti::open(path, override_calib.as_ref())?
    } else {
        folder::open(path, override_calib.as_ref())?
    };
    finish(&mut ds)?;
    Ok(ds)
}

/// Common checks: non-empty, files exist, timestamps increase, image size known.
fn finish(ds: &mut Dataset) -> Result<(), DatasetError> {
    let Some(first) = ds.frames.first() else {
        return Err(DatasetError::Empty {
            path: ds.root.clone(),
        });
    };
    let (w, h) = image::image_dimensions(&first.image_path).map_err(|e| DatasetError::Image {
        path: first.image_path.clone(),
        source: e,
    })?;
    if ds.camera.width == 0 || ds.camera.height == 0 {
        ds.camera.width = w;
        ds.camera.height = h;
    } else if (w, h) != (ds.camera.width, ds.camera.height) {
        return Err(DatasetError::ImageSize {
            path: first.image_path.clone(),
            found_w: w,
            found_h: h,
            want_w: ds.camera.width,
            want_h: ds.camera.height,
        });
    }
    for pair in ds.frames.windows(2) {
        if pair[1].timestamp_s.partial_cmp(&pair[0].timestamp_s)
            != Some(std::cmp::Ordering::Greater)
        {
            return Err(DatasetError::WrongLayout {
                path: pair[1].image_path.clone(),
                message: format!(
                    "timestamp {} of frame {} does not increase after {}",
                    pair[1].timestamp_s, pair[1].index, pair[0].timestamp_s
                ),
            });
        }
    }
    Ok(())
}

pub(crate) fn check_exists(frames: &[FrameRef], listed_in: &Path) -> Result<(), DatasetError> {
    for f in frames {
        if !f.image_path.is_file() {
            return Err(DatasetError::MissingFrame {
                path: f.image_path.clone(),
                index: f.index,
                listed_in: listed_in.to_path_buf(),
            });
        }
    }
    Ok(())
}

impl Dataset {
    /// Decode a frame's image as stored (colour or grey), checking its size against the calibration.
    pub fn load_image(&self, frame: &FrameRef) -> Result<image::DynamicImage, DatasetError> {
        let img = image::open(&frame.image_path).map_err(|e| DatasetError::Image {
            path: frame.image_path.clone(),
            source: e,
        })?;
        if (img.width(), img.height()) != (self.camera.width, self.camera.height) {
            return Err(DatasetError::ImageSize {
                path: frame.image_path.clone(),
                found_w: img.width(),
                found_h: img.height(),
                want_w: self.camera.width,
                want_h: self.camera.height,
            });
        }
        Ok(img)
    }

    /// Decode a frame as 8-bit grey (ITU-R BT.601 luma, as `image` converts).
    pub fn load_gray(&self, frame: &FrameRef) -> Result<image::GrayImage, DatasetError> {
        Ok(self.load_image(frame)?.into_luma8())
    }
}

#[cfg(test)]
pub(crate) mod tests;
