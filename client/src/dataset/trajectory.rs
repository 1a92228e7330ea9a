//! TUM trajectory files: one pose per line, `timestamp tx ty tz qx qy qz qw`.
//!
//! Each pose is `world_from_camera`: it maps camera coordinates into the world frame (its
//! translation is the camera centre in the world), unit quaternion written qx qy qz qw (w last).
//! `#` lines are comments.

use std::io::Write;
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::{DatasetError, read_text};

/// Tolerance on |q| − 1 before a quaternion is rejected (it is normalised otherwise).
const QUAT_NORM_TOL: f64 = 1e-3;

/// Read a TUM-format trajectory: `(timestamp_s, world_from_camera)` in file order.
pub fn read_tum_trajectory(path: &Path) -> Result<Vec<(f64, Isometry3<f64>)>, DatasetError> {
    parse_tum_trajectory(&read_text(path)?, path)
}

/// Parse TUM-format trajectory text (`path` is named in errors).
pub fn parse_tum_trajectory(
    text: &str,
    path: &Path,
) -> Result<Vec<(f64, Isometry3<f64>)>, DatasetError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let vals = line
            .split_whitespace()
            .map(str::parse::<f64>)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| DatasetError::parse(path, i + 1, "holds a non-number"))?;
        if vals.len() != 8 {
            return Err(DatasetError::parse(
                path,
                i + 1,
                format!(
                    "{} values; expected 8 (timestamp tx ty tz qx qy qz qw)",
                    vals.len()
                ),
            ));
        }
        if let Some(v) = vals.iter().find(|v| !v.is_finite()) {
            return Err(DatasetError::parse(
                path,
                i + 1,
                format!("value {v} is not finite"),
            ));
        }
        let q = Quaternion::new(vals[7], vals[4], vals[5], vals[6]);
        if (q.norm() - 1.0).abs() > QUAT_NORM_TOL {
            return Err(DatasetError::parse(
                path,
                i + 1,
                format!(
                    "quaternion norm {:.6} is not 1 (±{QUAT_NORM_TOL})",
                    q.norm()
                ),
            ));
        }
        let pose = Isometry3::from_parts(
            Translation3::new(vals[1], vals[2], vals[3]),
            UnitQuaternion::from_quaternion(q),
        );
        out.push((vals[0], pose));
    }
    Ok(out)
}

/// Format poses as TUM text (timestamps in their shortest exact decimal form).
pub fn format_tum_trajectory(poses: &[(f64, Isometry3<f64>)]) -> String {
    let mut s = String::with_capacity(poses.len() * 96);
    for (t, p) in poses {
        let tr = p.translation.vector;
        let q = p.rotation.quaternion();
        s.push_str(&format!(
            "{t} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
            tr.x, tr.y, tr.z, q.i, q.j, q.k, q.w
        ));
    }
    s
}

/// Write poses (`timestamp_s`, `world_from_camera`) as a TUM trajectory file.
pub fn write_tum_trajectory(
    path: &Path,
    poses: &[(f64, Isometry3<f64>)],
) -> Result<(), DatasetError> {
    let mut f = std::fs::File::create(path).map_err(|e| DatasetError::io(path, e))?;
    f.write_all(format_tum_trajectory(poses).as_bytes())
        .map_err(|e| DatasetError::io(path, e))
}
