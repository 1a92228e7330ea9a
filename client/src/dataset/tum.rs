//! TUM RGB-D layout: `rgb.txt` (`timestamp filename`), calibration in `camera.txt`.

use std::path::Path;

use super::calib::{CameraCalibration, read_calibration_file, tum_calibration_for};
use super::{Dataset, DatasetError, DatasetKind, FrameRef, check_exists, read_text};

pub(super) fn open(
    root: &Path,
    calib: Option<&CameraCalibration>,
) -> Result<Dataset, DatasetError> {
    let list = root.join("rgb.txt");
    let frames = parse_rgb_list(&read_text(&list)?, root, &list)?;
    check_exists(&frames, &list)?;
    let camera = match calib {
        Some(c) => c.clone(),
        None => {
            let cam_file = root.join("camera.txt");
            if cam_file.is_file() {
                read_calibration_file(&cam_file)?
            } else {
                let name = root
                    .canonicalize()
                    .ok()
                    .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .unwrap_or_default();
                tum_calibration_for(&name).ok_or_else(|| DatasetError::WrongLayout {
                    path: cam_file.clone(),
                    message: "no calibration: add camera.txt (`fx 517.3` lines) or pass --calib \
                              (the folder name names no freiburg1/2/3 camera)"
                        .into(),
                })?
            }
        }
    };
    Ok(Dataset {
        kind: DatasetKind::Tum,
        root: root.to_path_buf(),
        camera,
        frames,
        poses: None,
        bag: None,
        video: None,
        max_frames: None,
    })
}

/// Parse a TUM `rgb.txt`: `#` comments, then `timestamp_s relative/path` per line.
pub(super) fn parse_rgb_list(
    text: &str,
    root: &Path,
    list: &Path,
) -> Result<Vec<FrameRef>, DatasetError> {
    let mut frames = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let (Some(ts), Some(file)) = (it.next(), it.next()) else {
            return Err(DatasetError::parse(
                list,
                i + 1,
                "expected `timestamp filename`",
            ));
        };
        let timestamp_s: f64 =
            ts.parse()
                .ok()
                .filter(|t: &f64| t.is_finite())
                .ok_or_else(|| {
                    DatasetError::parse(list, i + 1, format!("timestamp `{ts}` is not a number"))
                })?;
        frames.push(FrameRef {
            index: frames.len(),
            timestamp_s,
            source: super::FrameSource::File(root.join(file)),
        });
    }
    Ok(frames)
}
