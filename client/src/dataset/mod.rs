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
//! - **Bags** ([`bag`]): a ROS 1 `.bag`, a rosbag2 folder or its `.db3` / `.mcap` file, or a
//!   plain `.mcap`: frames from an image topic (raw `Image` or `CompressedImage`), stamps from
//!   their headers, calibration from the paired `CameraInfo` (or `--calib`), optionally poses
//!   and depth from other topics ([`bag::select`] says how topics are chosen).
//! - **Videos** ([`video`]): `mp4`, `mkv`, `avi`, `mov`, `webm`, decoded by FFmpeg, stamped by
//!   the container, intrinsics from `--calib`.
//!
//! A `--calib` override is either a DPVO-style one-line file `fx fy cx cy [k1 k2 p1 p2 [k3]]` or
//! a key-value file like TUM's `camera.txt`; it replaces the layout's own calibration.

pub mod bag;
mod calib;
mod euroc;
mod folder;
mod kitti;
pub mod trajectory;
mod tum;
pub mod video;

pub use calib::{CameraCalibration, parse_calibration_text};
pub use trajectory::{read_tum_trajectory, write_tum_trajectory};

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Isometry3;

use bag::select::{BagFrame, TopicChoice};
use bag::{Bag, MessageKind, MessageRef};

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
    /// A ROS 1 / ROS 2 bag or an MCAP file.
    Bag(bag::Container),
    /// A video file.
    Video,
    /// A live V4L2 camera: frames arrive as the odometry asks for them.
    Camera,
}

/// Where a frame's image is.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameSource {
    /// An image file (absolute or root-relative).
    File(PathBuf),
    /// A message of the dataset's bag image topic.
    Message(MessageRef),
    /// A frame (presentation order) of the dataset's video.
    VideoFrame(usize),
}

/// One frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRef {
    /// Position in [`Dataset::frames`] (0-based).
    pub index: usize,
    /// Capture time in seconds, as the dataset gives it (EuRoC nanoseconds are divided by 1e9;
    /// a bag message's header stamp as [`bag::msgs::stamp_seconds`] rounds it).
    pub timestamp_s: f64,
    pub source: FrameSource,
}

impl FrameRef {
    /// The image file, `None` for a bag message.
    pub fn image_path(&self) -> Option<&Path> {
        match &self.source {
            FrameSource::File(p) => Some(p),
            FrameSource::Message(_) | FrameSource::VideoFrame(_) => None,
        }
    }
}

/// What a dataset read from a bag keeps: the bag and the topics chosen.
#[derive(Debug)]
pub struct BagSource {
    pub bag: Bag,
    pub image_topic: usize,
    /// Depth frames (stamp order) and the 16-bit units per metre of `16UC1` messages.
    pub depth: Option<(usize, Vec<BagFrame>)>,
    /// `16UC1` depth units per metre (REP 118: millimetres).
    pub depth_units_per_metre: f32,
}

/// How to open a dataset: calibration override and, for bags, which topics to read.
#[derive(Debug, Clone, Default)]
pub struct OpenOptions {
    /// A calibration file replacing the dataset's (`fx fy cx cy [k1 k2 p1 p2 [k3]]`).
    pub calib: Option<PathBuf>,
    pub topics: TopicChoice,
    /// Read a pose track from the bag (the named or only pose topic).
    pub poses: bool,
    /// Read depth frames from the bag (the named or only depth topic).
    pub depth: bool,
    /// Units per metre of `16UC1` depth images (default 1000, REP 118's millimetres).
    pub depth_units_per_metre: Option<f32>,
    /// Read at most this many frames (a live camera stops after them).
    pub max_frames: Option<usize>,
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
    /// `(stamp s, world_from_camera)` from the bag's pose topic, when asked for.
    pub poses: Option<Vec<(f64, Isometry3<f64>)>>,
    /// The bag frames come from (`None` for folders).
    pub bag: Option<Arc<BagSource>>,
    /// The video (or live camera) frames come from.
    pub video: Option<Arc<video::Video>>,
    /// A live camera stops after this many frames.
    pub max_frames: Option<usize>,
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
    #[error(transparent)]
    Bag(#[from] bag::BagError),
    #[error(transparent)]
    Video(#[from] video::VideoError),
    #[error("{path}: {topic} message at {timestamp_s} s: {message}")]
    BagMessage {
        path: PathBuf,
        topic: String,
        timestamp_s: f64,
        message: String,
    },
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
    open_with(
        path,
        &OpenOptions {
            calib: calib_override.map(Path::to_path_buf),
            ..OpenOptions::default()
        },
    )
}

/// [`open`] with bag topics: a bag file or rosbag2 folder is read as [`bag`] says; any other
/// folder as [`open`] does (then `options.poses` / `options.depth` are ignored: the commands
/// read poses and depth of folders from their own files).
pub fn open_with(path: &Path, options: &OpenOptions) -> Result<Dataset, DatasetError> {
    let override_calib = options
        .calib
        .as_deref()
        .map(calib::read_calibration_file)
        .transpose()?;
    if path.to_str().is_some_and(|p| p.starts_with("/dev/video")) {
        return open_camera(path, override_calib, options.max_frames);
    }
    let mut ds = if video::looks_like_video(path) {
        open_video(path, override_calib)?
    } else if bag::looks_like_bag(path) {
        open_bag(path, override_calib, options)?
    } else {
        let meta = std::fs::metadata(path).map_err(|e| DatasetError::io(path, e))?;
        if !meta.is_dir() {
            return Err(DatasetError::WrongLayout {
                path: path.to_path_buf(),
                message: "expected a dataset folder or a .bag, .db3 or .mcap file".into(),
            });
        }
        if path.join("rgb.txt").is_file() {
            tum::open(path, override_calib.as_ref())?
        } else if let Some(cam0) = euroc::find_cam0(path) {
            euroc::open(&cam0, override_calib.as_ref())?
        } else if kitti::looks_like(path) {
            kitti::open(path, override_calib.as_ref())?
        } else {
            folder::open(path, override_calib.as_ref())?
        }
    };
    ds.max_frames = options.max_frames;
    finish(&mut ds)?;
    Ok(ds)
}

/// A video file: frames and times from the container, the calibration from `--calib`.
fn open_video(path: &Path, calib: Option<CameraCalibration>) -> Result<Dataset, DatasetError> {
    let camera = calib.ok_or_else(|| DatasetError::WrongLayout {
        path: path.to_path_buf(),
        message: "a video carries no calibration: pass --calib FILE \
                  (`fx fy cx cy [k1 k2 p1 p2 [k3]]`)"
            .into(),
    })?;
    let v = video::Video::open(path)?;
    Ok(Dataset {
        kind: DatasetKind::Video,
        root: path.to_path_buf(),
        camera,
        frames: v
            .timestamps
            .iter()
            .enumerate()
            .map(|(index, t)| FrameRef {
                index,
                timestamp_s: *t,
                source: FrameSource::VideoFrame(index),
            })
            .collect(),
        poses: None,
        bag: None,
        video: Some(Arc::new(v)),
        max_frames: None,
    })
}

/// Common checks: non-empty, files exist, timestamps increase, image size known; at most
/// `max_frames` frames.
fn finish(ds: &mut Dataset) -> Result<(), DatasetError> {
    if let Some(m) = ds.max_frames {
        ds.frames.truncate(m);
    }
    let Some(first) = ds.frames.first() else {
        return Err(DatasetError::Empty {
            path: ds.root.clone(),
        });
    };
    let first = first.clone();
    let (w, h) = match &first.source {
        FrameSource::File(p) => image::image_dimensions(p).map_err(|e| DatasetError::Image {
            path: p.clone(),
            source: e,
        })?,
        FrameSource::Message(_) | FrameSource::VideoFrame(_) => {
            let img = ds.decode_frame(&first)?;
            (img.width(), img.height())
        }
    };
    if ds.camera.width == 0 || ds.camera.height == 0 {
        ds.camera.width = w;
        ds.camera.height = h;
    } else if (w, h) != (ds.camera.width, ds.camera.height) {
        return Err(DatasetError::ImageSize {
            path: ds.frame_label(&first),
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
                path: ds.frame_label(&pair[1]),
                message: format!(
                    "timestamp {} of frame {} does not increase after {}",
                    pair[1].timestamp_s, pair[1].index, pair[0].timestamp_s
                ),
            });
        }
    }
    Ok(())
}

/// A live V4L2 camera: calibration (with the image size) from `--calib`, frames as they come.
fn open_camera(
    path: &Path,
    calib: Option<CameraCalibration>,
    max_frames: Option<usize>,
) -> Result<Dataset, DatasetError> {
    if !path.exists() {
        return Err(DatasetError::WrongLayout {
            path: path.to_path_buf(),
            message: "no such V4L2 camera (`ls /dev/video*` lists the cameras; is the device \
                      connected and its driver loaded?)"
                .into(),
        });
    }
    let camera = calib
        .filter(|c| c.width > 0 && c.height > 0)
        .ok_or_else(|| DatasetError::WrongLayout {
            path: path.to_path_buf(),
            message: "a live camera needs --calib FILE with its image size (key-value lines \
                      `fx … width 640 height 480`): the frames are captured at that size"
                .into(),
        })?;
    let v = video::Video::open_camera(path, camera.width, camera.height)?;
    live_dataset(v, camera, max_frames)
}

/// A dataset over a live source ([`video::Video::open_camera`], or in tests
/// [`video::Video::open_live`] on a file read at its frame rate); waits for its first frame.
pub fn live_dataset(
    source: video::Video,
    camera: CameraCalibration,
    max_frames: Option<usize>,
) -> Result<Dataset, DatasetError> {
    let mut ds = Dataset {
        kind: DatasetKind::Camera,
        root: source.path.clone(),
        camera,
        frames: Vec::new(),
        poses: None,
        bag: None,
        video: Some(Arc::new(source)),
        max_frames,
    };
    // The first frame proves the camera works (or says why not).
    ds.next_live_frame()?;
    Ok(ds)
}

pub(crate) fn check_exists(frames: &[FrameRef], listed_in: &Path) -> Result<(), DatasetError> {
    for f in frames {
        let Some(path) = f.image_path() else { continue };
        if !path.is_file() {
            return Err(DatasetError::MissingFrame {
                path: path.to_path_buf(),
                index: f.index,
                listed_in: listed_in.to_path_buf(),
            });
        }
    }
    Ok(())
}

impl Dataset {
    /// Whether frames keep arriving (a live camera): take them with [`Dataset::next_live_frame`].
    pub fn is_live(&self) -> bool {
        self.video.as_ref().is_some_and(|v| v.is_live())
    }

    /// Waits for a live camera's next frame and appends it to [`Dataset::frames`]; `Ok(None)`
    /// when the camera stopped or `max_frames` were read. Frames that arrived while the caller
    /// was busy are skipped (the newest is taken).
    pub fn next_live_frame(&mut self) -> Result<Option<&FrameRef>, DatasetError> {
        let Some(v) = self.video.as_ref().filter(|v| v.is_live()) else {
            return Ok(None);
        };
        if self.max_frames.is_some_and(|m| self.frames.len() >= m) {
            return Ok(None);
        }
        let Some((index, timestamp_s)) = v.next_live()? else {
            return Ok(None);
        };
        debug_assert_eq!(index, self.frames.len());
        self.frames.push(FrameRef {
            index,
            timestamp_s,
            source: FrameSource::VideoFrame(index),
        });
        Ok(self.frames.last())
    }

    /// Names a frame in messages: its file, or `BAG#TOPIC@STAMP`.
    pub fn frame_label(&self, frame: &FrameRef) -> PathBuf {
        match (&frame.source, &self.bag) {
            (FrameSource::File(p), _) => p.clone(),
            (FrameSource::Message(_), Some(b)) => PathBuf::from(format!(
                "{}#{}@{}",
                b.bag.path.display(),
                b.bag.topics[b.image_topic].name,
                frame.timestamp_s
            )),
            (FrameSource::Message(_), None) => self.root.clone(),
            (FrameSource::VideoFrame(i), _) => PathBuf::from(format!(
                "{}#frame{i}@{}",
                self.root.display(),
                frame.timestamp_s
            )),
        }
    }

    fn bag_error(&self, topic: usize, timestamp_s: f64, message: String) -> DatasetError {
        let b = self.bag.as_ref().expect("a bag dataset");
        DatasetError::BagMessage {
            path: b.bag.path.clone(),
            topic: b.bag.topics[topic].name.clone(),
            timestamp_s,
            message,
        }
    }

    /// Decodes a frame without checking its size.
    fn decode_frame(&self, frame: &FrameRef) -> Result<image::DynamicImage, DatasetError> {
        match &frame.source {
            FrameSource::File(p) => image::open(p).map_err(|e| DatasetError::Image {
                path: p.clone(),
                source: e,
            }),
            FrameSource::VideoFrame(i) => {
                let v = self
                    .video
                    .as_ref()
                    .expect("video frames come with their video");
                Ok(image::DynamicImage::ImageRgb8((*v.frame(*i)?).clone()))
            }
            FrameSource::Message(at) => {
                let b = self.bag.as_ref().expect("bag frames come with their bag");
                let topic = b.image_topic;
                let enc = bag::select::encoding(&b.bag, topic);
                let bytes = b.bag.read(*at)?;
                let err = |m: String| self.bag_error(topic, frame.timestamp_s, m);
                match b.bag.topics[topic].kind {
                    MessageKind::CompressedImage => {
                        let m = bag::msgs::compressed_image(enc, &bytes)
                            .map_err(|e| err(e.to_string()))?;
                        image::load_from_memory(&m.data)
                            .map_err(|e| err(format!("format `{}`: {e}", m.format)))
                    }
                    _ => {
                        let m = bag::msgs::image(enc, &bytes).map_err(|e| err(e.to_string()))?;
                        bag::pixels::to_dynamic_image(&m).map_err(|e| err(e.to_string()))
                    }
                }
            }
        }
    }

    /// A frame as the encoded image file to send: the file's bytes, a `CompressedImage`'s JPEG
    /// or PNG as recorded, or a raw `Image` encoded as PNG (lossless: the server decodes the
    /// very pixels of the message).
    pub fn encoded_image(&self, frame: &FrameRef) -> Result<Vec<u8>, DatasetError> {
        match &frame.source {
            FrameSource::File(p) => std::fs::read(p).map_err(|e| DatasetError::io(p, e)),
            FrameSource::VideoFrame(_) => {
                let img = self.load_image(frame)?;
                encode_png(&img).map_err(|message| DatasetError::WrongLayout {
                    path: self.frame_label(frame),
                    message,
                })
            }
            FrameSource::Message(at) => {
                let b = self.bag.as_ref().expect("bag frames come with their bag");
                if b.bag.topics[b.image_topic].kind == MessageKind::CompressedImage {
                    let enc = bag::select::encoding(&b.bag, b.image_topic);
                    let bytes = b.bag.read(*at)?;
                    let m = bag::msgs::compressed_image(enc, &bytes).map_err(|e| {
                        self.bag_error(b.image_topic, frame.timestamp_s, e.to_string())
                    })?;
                    if matches!(
                        image::guess_format(&m.data),
                        Ok(image::ImageFormat::Jpeg | image::ImageFormat::Png)
                    ) {
                        return Ok(m.data);
                    }
                }
                let img = self.load_image(frame)?;
                encode_png(&img).map_err(|m| self.bag_error(b.image_topic, frame.timestamp_s, m))
            }
        }
    }

    /// The bag's depth frame nearest to `timestamp_s` within `max_dt` s, as a 16-bit PNG and its
    /// units per metre; `None` without a depth topic or a close enough frame.
    pub fn depth_png_near(
        &self,
        timestamp_s: f64,
        max_dt: f64,
    ) -> Result<Option<(Vec<u8>, f32)>, DatasetError> {
        let Some(b) = &self.bag else { return Ok(None) };
        let Some((topic, frames)) = &b.depth else {
            return Ok(None);
        };
        let best = nearest_in_time(frames, timestamp_s, max_dt, |f| f.timestamp_s);
        let Some(f) = best else { return Ok(None) };
        let err = |m: String| self.bag_error(*topic, f.timestamp_s, m);
        let bytes = b.bag.read(f.at)?;
        let m = bag::msgs::image(bag::select::encoding(&b.bag, *topic), &bytes)
            .map_err(|e| err(e.to_string()))?;
        let d = bag::pixels::to_depth_map(&m, b.depth_units_per_metre)
            .map_err(|e| err(e.to_string()))?;
        let png = encode_png(&image::DynamicImage::ImageLuma16(d.image)).map_err(err)?;
        Ok(Some((png, d.units_per_metre)))
    }

    /// Decode a frame's image as stored (colour or grey), checking its size against the calibration.
    pub fn load_image(&self, frame: &FrameRef) -> Result<image::DynamicImage, DatasetError> {
        let img = self.decode_frame(frame)?;
        if (img.width(), img.height()) != (self.camera.width, self.camera.height) {
            return Err(DatasetError::ImageSize {
                path: self.frame_label(frame),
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

/// The element of `items` (sorted by `stamp`, seconds) nearest in time to `t` and at most
/// `max_dt` from it; the earlier of two equally near.
pub fn nearest_in_time<T>(
    items: &[T],
    t: f64,
    max_dt: f64,
    stamp: impl Fn(&T) -> f64,
) -> Option<&T> {
    let i = items.partition_point(|x| stamp(x) < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| items.get(j))
        .min_by(|a, b| (stamp(a) - t).abs().total_cmp(&(stamp(b) - t).abs()))
        .filter(|x| (stamp(x) - t).abs() <= max_dt)
}

fn encode_png(img: &image::DynamicImage) -> Result<Vec<u8>, String> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| format!("cannot encode as PNG: {e}"))?;
    Ok(out.into_inner())
}

/// A dataset from a bag (see [`bag`]).
fn open_bag(
    path: &Path,
    override_calib: Option<CameraCalibration>,
    options: &OpenOptions,
) -> Result<Dataset, DatasetError> {
    let b = Bag::open(path)?;
    let choice = &options.topics;
    let image_topic = bag::select::image_topic(&b, choice)?;
    let camera = match override_calib {
        Some(c) => c,
        None => match bag::select::camera_info_topic(&b, choice, image_topic)? {
            Some(t) => bag::select::calibration(&b, t)?,
            None => {
                return Err(DatasetError::WrongLayout {
                    path: b.path.clone(),
                    message: format!(
                        "no sensor_msgs/CameraInfo topic for {}: pass --camera-info-topic or \
                         --calib (`fx fy cx cy [k1 k2 p1 p2 [k3]]`)",
                        b.topics[image_topic].name
                    ),
                });
            }
        },
    };
    let frames: Vec<FrameRef> = bag::select::frames(&b, image_topic)?
        .into_iter()
        .enumerate()
        .map(|(index, f)| FrameRef {
            index,
            timestamp_s: f.timestamp_s,
            source: FrameSource::Message(f.at),
        })
        .collect();
    let poses = if options.poses {
        match bag::select::pose_topic(&b, choice)? {
            Some(t) => Some(bag::select::poses(&b, t, choice.tf_frames.as_ref())?),
            None => None,
        }
    } else {
        None
    };
    let depth = if options.depth {
        let t = bag::select::depth_topic(&b, choice)?;
        Some((t, bag::select::frames(&b, t)?))
    } else {
        None
    };
    Ok(Dataset {
        kind: DatasetKind::Bag(b.container),
        root: path.to_path_buf(),
        camera,
        frames,
        poses,
        video: None,
        max_frames: None,
        bag: Some(Arc::new(BagSource {
            bag: b,
            image_topic,
            depth,
            depth_units_per_metre: options.depth_units_per_metre.unwrap_or(1000.0),
        })),
    })
}

#[cfg(test)]
pub(crate) mod tests;
