//! KITTI odometry layout: `image_0/` (grey, left) or `image_2/` (colour, left), `calib.txt` with
//! the 3×4 projection matrices `P0:` … `P3:`, `times.txt` (seconds, one line per frame).
//!
//! `image_0` is preferred and uses `P0`; with only `image_2`, `P2` is used. KITTI images are
//! rectified: no distortion.

use std::path::Path;

use super::calib::CameraCalibration;
use super::{Dataset, DatasetError, DatasetKind, FrameRef, check_exists, read_text};

pub(super) fn looks_like(root: &Path) -> bool {
    root.join("times.txt").is_file()
        && (root.join("image_0").is_dir() || root.join("image_2").is_dir())
}

pub(super) fn open(
    root: &Path,
    calib: Option<&CameraCalibration>,
) -> Result<Dataset, DatasetError> {
    let (img_dir, p_key) = if root.join("image_0").is_dir() {
        ("image_0", "P0")
    } else {
        ("image_2", "P2")
    };
    let times = root.join("times.txt");
    let text = read_text(&times)?;
    let mut frames = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let t: f64 = line
            .parse()
            .ok()
            .filter(|t: &f64| t.is_finite())
            .ok_or_else(|| {
                DatasetError::parse(&times, i + 1, format!("`{line}` is not a time in seconds"))
            })?;
        let index = frames.len();
        frames.push(FrameRef {
            index,
            timestamp_s: t,
            source: super::FrameSource::File(root.join(img_dir).join(format!("{index:06}.png"))),
        });
    }
    check_exists(&frames, &times)?;
    let camera = match calib {
        Some(c) => c.clone(),
        None => parse_calib_txt(&root.join("calib.txt"), p_key)?,
    };
    Ok(Dataset {
        kind: DatasetKind::Kitti,
        root: root.to_path_buf(),
        camera,
        frames,
        poses: None,
        bag: None,
        video: None,
        max_frames: None,
    })
}

/// fx, fy, cx, cy from the line `P?: p00 p01 … p23` of a KITTI `calib.txt` (entries 0, 5, 2, 6).
pub(super) fn parse_calib_txt(path: &Path, key: &str) -> Result<CameraCalibration, DatasetError> {
    if !path.is_file() {
        return Err(DatasetError::WrongLayout {
            path: path.to_path_buf(),
            message: "KITTI layout without calib.txt (needs the `P0:`/`P2:` lines); pass --calib"
                .into(),
        });
    }
    let text = read_text(path)?;
    let prefix = format!("{key}:");
    let (no, rest) = text
        .lines()
        .enumerate()
        .find_map(|(i, l)| l.trim().strip_prefix(&prefix).map(|r| (i + 1, r)))
        .ok_or_else(|| DatasetError::Calibration {
            path: path.to_path_buf(),
            message: format!("no `{prefix}` line"),
        })?;
    let p = rest
        .split_whitespace()
        .map(str::parse::<f64>)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| DatasetError::parse(path, no, format!("`{prefix}` holds a non-number")))?;
    if p.len() != 12 {
        return Err(DatasetError::parse(
            path,
            no,
            format!("`{prefix}` has {} values, expected 12 (3×4)", p.len()),
        ));
    }
    let calib = CameraCalibration::pinhole(p[0], p[5], p[2], p[6], 0, 0);
    super::calib::validate(&calib, path)?;
    Ok(calib)
}
