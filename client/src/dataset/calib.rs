//! Pinhole + OpenCV radial-tangential calibration and its text formats.

use std::path::Path;

use super::{DatasetError, read_text};

/// Pinhole intrinsics of the input images (pixels) with OpenCV radial-tangential distortion:
/// loopd's one camera model, [`loopd_geometry::Camera`], under the client's historical name.
///
/// A camera point (x, y, z) maps to the normalised coordinates (x/z, y/z), is distorted by
/// `distortion` = [k1, k2, p1, p2, (k3)] as in OpenCV's `projectPoints`, then to pixels by
/// u = fx·x' + cx, v = fy·y' + cy (pixel centres at integer coordinates). An empty
/// `distortion` means an undistorted pinhole camera. A width or height of 0 means not known yet
/// ([`super::open`] fills them from the first frame).
pub use loopd_geometry::Camera as CameraCalibration;

/// Check that the values of `c` make a usable camera; `path` names the source in the error.
pub(crate) fn validate(c: &CameraCalibration, path: &Path) -> Result<(), DatasetError> {
    let bad = |m: String| DatasetError::Calibration {
        path: path.to_path_buf(),
        message: m,
    };
    for (name, v) in [("fx", c.fx), ("fy", c.fy)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(bad(format!(
                "{name} = {v} must be a positive focal length in pixels"
            )));
        }
    }
    for (name, v) in [("cx", c.cx), ("cy", c.cy)] {
        if !v.is_finite() {
            return Err(bad(format!("{name} = {v} is not finite")));
        }
    }
    if !matches!(c.distortion.len(), 0 | 4 | 5) {
        return Err(bad(format!(
            "{} distortion coefficients; expected none, 4 (k1 k2 p1 p2) or 5 (k1 k2 p1 p2 k3)",
            c.distortion.len()
        )));
    }
    if let Some(k) = c.distortion.iter().find(|k| !k.is_finite()) {
        return Err(bad(format!("distortion coefficient {k} is not finite")));
    }
    Ok(())
}

/// Read a calibration file in either supported format (see [`parse_calibration_text`]).
pub(crate) fn read_calibration_file(path: &Path) -> Result<CameraCalibration, DatasetError> {
    let text = read_text(path)?;
    parse_calibration_text(&text, path)
}

/// Parse calibration text. Two formats:
/// - DPVO one-line: `fx fy cx cy [k1 k2 p1 p2 [k3]]` (whitespace separated, first non-comment line);
/// - key-value lines `name value` with names fx fy cx cy [k1 k2 p1 p2 k3] [width height]
///   (`#` starts a comment), as TUM's `camera.txt`.
///
/// `path` is only used in error messages.
pub fn parse_calibration_text(text: &str, path: &Path) -> Result<CameraCalibration, DatasetError> {
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("").trim()))
        .filter(|(_, l)| !l.is_empty())
        .collect();
    let Some(&(first_no, first)) = lines.first() else {
        return Err(DatasetError::Calibration {
            path: path.to_path_buf(),
            message: "empty file; expected `fx fy cx cy [k1 k2 p1 p2 [k3]]` or `fx <value>` lines"
                .into(),
        });
    };
    let starts_numeric = first
        .split_whitespace()
        .next()
        .is_some_and(|t| t.parse::<f64>().is_ok());
    let calib = if starts_numeric {
        parse_one_line(first, first_no, path)?
    } else {
        parse_key_value(&lines, path)?
    };
    validate(&calib, path)?;
    Ok(calib)
}

fn parse_one_line(
    line: &str,
    line_no: usize,
    path: &Path,
) -> Result<CameraCalibration, DatasetError> {
    let vals = line
        .split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| DatasetError::parse(path, line_no, format!("`{t}` is not a number")))
        })
        .collect::<Result<Vec<f64>, _>>()?;
    if !matches!(vals.len(), 4 | 8 | 9) {
        return Err(DatasetError::Calibration {
            path: path.to_path_buf(),
            message: format!(
                "line {line_no} has {} numbers; expected `fx fy cx cy [k1 k2 p1 p2 [k3]]` (4, 8 or 9)",
                vals.len()
            ),
        });
    }
    Ok(CameraCalibration {
        fx: vals[0],
        fy: vals[1],
        cx: vals[2],
        cy: vals[3],
        distortion: vals[4..].to_vec(),
        width: 0,
        height: 0,
    })
}

fn parse_key_value(
    lines: &[(usize, &str)],
    path: &Path,
) -> Result<CameraCalibration, DatasetError> {
    let mut get = std::collections::HashMap::new();
    for &(no, l) in lines {
        let mut it = l
            .split(|c: char| c.is_whitespace() || c == ':' || c == '=')
            .filter(|t| !t.is_empty());
        let (Some(key), Some(val), None) = (it.next(), it.next(), it.next()) else {
            return Err(DatasetError::parse(
                path,
                no,
                format!("expected `name value`, found `{l}`"),
            ));
        };
        let v: f64 = val.parse().map_err(|_| {
            DatasetError::parse(
                path,
                no,
                format!("value `{val}` of `{key}` is not a number"),
            )
        })?;
        get.insert(key.to_ascii_lowercase(), v);
    }
    let need = |k: &str| {
        get.get(k)
            .copied()
            .ok_or_else(|| DatasetError::Calibration {
                path: path.to_path_buf(),
                message: format!("missing `{k}`"),
            })
    };
    let (fx, fy, cx, cy) = (need("fx")?, need("fy")?, need("cx")?, need("cy")?);
    let dist_keys = ["k1", "k2", "p1", "p2"];
    let present = dist_keys.iter().filter(|k| get.contains_key(**k)).count();
    let mut distortion = Vec::new();
    if present > 0 || get.contains_key("k3") {
        for k in dist_keys {
            distortion.push(get.get(k).copied().unwrap_or(0.0));
        }
        if let Some(&k3) = get.get("k3") {
            distortion.push(k3);
        }
    }
    let size = |k: &str| -> Result<u32, DatasetError> {
        match get.get(k) {
            None => Ok(0),
            Some(&v) if v >= 1.0 && v.fract() == 0.0 && v < 1e6 => Ok(v as u32),
            Some(&v) => Err(DatasetError::Calibration {
                path: path.to_path_buf(),
                message: format!("`{k}` = {v} is not a positive whole number of pixels"),
            }),
        }
    };
    Ok(CameraCalibration {
        fx,
        fy,
        cx,
        cy,
        distortion,
        width: size("width")?,
        height: size("height")?,
    })
}

/// The published TUM RGB-D calibration of a Kinect, chosen by the `freiburgN`/`frN` in a
/// folder name (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats).
pub(crate) fn tum_calibration_for(name: &str) -> Option<CameraCalibration> {
    let n = name.to_ascii_lowercase();
    let which = ["freiburg1", "fr1"]
        .iter()
        .any(|p| n.contains(p))
        .then_some(1)
        .or_else(|| {
            ["freiburg2", "fr2"]
                .iter()
                .any(|p| n.contains(p))
                .then_some(2)
        })
        .or_else(|| {
            ["freiburg3", "fr3"]
                .iter()
                .any(|p| n.contains(p))
                .then_some(3)
        })?;
    let (k, d): ([f64; 4], Vec<f64>) = match which {
        1 => (
            [517.3, 516.5, 318.6, 255.3],
            vec![0.2624, -0.9531, -0.0054, 0.0026, 1.1633],
        ),
        2 => (
            [520.9, 521.0, 325.1, 249.7],
            vec![0.2312, -0.7849, -0.0033, -0.0001, 0.9172],
        ),
        _ => ([535.4, 539.2, 320.1, 247.6], Vec::new()),
    };
    Some(CameraCalibration {
        fx: k[0],
        fy: k[1],
        cx: k[2],
        cy: k[3],
        distortion: d,
        width: 640,
        height: 480,
    })
}
