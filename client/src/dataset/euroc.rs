//! EuRoC MAV layout: `mav0/cam0/data.csv` (`timestamp_ns,filename`), images in
//! `mav0/cam0/data/`, calibration in `mav0/cam0/sensor.yaml`.

use std::path::{Path, PathBuf};

use super::calib::CameraCalibration;
use super::{Dataset, DatasetError, DatasetKind, FrameRef, check_exists, read_text};

/// The `cam0` folder of a EuRoC sequence given the sequence folder, `mav0` or `cam0` itself.
pub(super) fn find_cam0(root: &Path) -> Option<PathBuf> {
    [
        root.join("mav0/cam0"),
        root.join("cam0"),
        root.to_path_buf(),
    ]
    .into_iter()
    .find(|c| c.join("data.csv").is_file() && c.join("data").is_dir())
}

pub(super) fn open(
    cam0: &Path,
    calib: Option<&CameraCalibration>,
) -> Result<Dataset, DatasetError> {
    let csv = cam0.join("data.csv");
    let text = read_text(&csv)?;
    let mut frames = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split(',').map(str::trim);
        let (Some(ts), Some(file)) = (it.next(), it.next()) else {
            return Err(DatasetError::parse(
                &csv,
                i + 1,
                "expected `timestamp_ns,filename`",
            ));
        };
        let ns: u64 = ts.parse().map_err(|_| {
            DatasetError::parse(
                &csv,
                i + 1,
                format!("timestamp `{ts}` is not whole nanoseconds"),
            )
        })?;
        frames.push(FrameRef {
            index: frames.len(),
            timestamp_s: ns as f64 * 1e-9,
            source: super::FrameSource::File(cam0.join("data").join(file)),
        });
    }
    check_exists(&frames, &csv)?;
    let camera = match calib {
        Some(c) => c.clone(),
        None => parse_sensor_yaml(&cam0.join("sensor.yaml"))?,
    };
    Ok(Dataset {
        kind: DatasetKind::Euroc,
        root: cam0.to_path_buf(),
        camera,
        frames,
        poses: None,
        bag: None,
        video: None,
        max_frames: None,
    })
}

/// Read `intrinsics: [fx, fy, cx, cy]`, `distortion_coefficients: [k1, k2, p1, p2]` and
/// `resolution: [w, h]` from a EuRoC `sensor.yaml` (flow-style lists on one line, as EuRoC writes
/// them). Only `camera_model: pinhole` with `distortion_model: radial-tangential` is accepted.
pub(super) fn parse_sensor_yaml(path: &Path) -> Result<CameraCalibration, DatasetError> {
    let text = read_text(path)?;
    let bad = |m: String| DatasetError::Calibration {
        path: path.to_path_buf(),
        message: m,
    };
    let field = |key: &str| -> Option<(usize, String)> {
        text.lines().enumerate().find_map(|(i, l)| {
            let l = l.split('#').next().unwrap_or("").trim();
            l.strip_prefix(key)
                .and_then(|r| r.trim_start().strip_prefix(':'))
                .map(|r| (i + 1, r.trim().to_string()))
        })
    };
    let list = |key: &str, n: usize| -> Result<Vec<f64>, DatasetError> {
        let (no, v) = field(key).ok_or_else(|| bad(format!("missing `{key}: [...]`")))?;
        let inner = v
            .strip_prefix('[')
            .and_then(|r| r.strip_suffix(']'))
            .ok_or_else(|| {
                DatasetError::parse(path, no, format!("`{key}` is not a `[a, b, ...]` list"))
            })?;
        let vals = inner
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| DatasetError::parse(path, no, format!("`{key}` holds a non-number")))?;
        if vals.len() != n {
            return Err(DatasetError::parse(
                path,
                no,
                format!("`{key}` has {} values, expected {n}", vals.len()),
            ));
        }
        Ok(vals)
    };
    if let Some((_, m)) = field("camera_model")
        && m != "pinhole"
    {
        return Err(bad(format!(
            "camera_model `{m}` is not supported (only pinhole)"
        )));
    }
    if let Some((_, m)) = field("distortion_model")
        && m != "radial-tangential"
    {
        return Err(bad(format!(
            "distortion_model `{m}` is not supported (only radial-tangential)"
        )));
    }
    let k = list("intrinsics", 4)?;
    let d = list("distortion_coefficients", 4)?;
    let r = list("resolution", 2)?;
    let calib = CameraCalibration {
        fx: k[0],
        fy: k[1],
        cx: k[2],
        cy: k[3],
        distortion: d,
        width: r[0] as u32,
        height: r[1] as u32,
    };
    super::calib::validate(&calib, path)?;
    Ok(calib)
}
