//! Trajectories and the readers for evo's formats.
//!
//! Poses are `world_from_body` as 4×4 matrices, kept exactly as read (like evo, rotation
//! matrices from KITTI files are not re-orthonormalised; TUM/EuRoC quaternions are normalised when
//! converted, as `transformations.quaternion_matrix` does).
//! - TUM: `timestamp x y z qx qy qz qw`, whitespace separated, `#` comments.
//! - KITTI: 12 numbers per row, a row-major 3×4 `[R|t]`; no timestamps.
//! - EuRoC ASL csv: `timestamp[ns], x, y, z, qw, qx, qy, qz, …`; stamps are divided by 1e9.

use std::path::Path;

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3};

use crate::error::EvalError;

/// A sequence of poses, optionally time-stamped (seconds).
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// Timestamps (s); `None` for KITTI files.
    pub stamps: Option<Vec<f64>>,
    /// `world_from_body` 4×4 matrices.
    pub poses: Vec<Matrix4<f64>>,
}

impl Trajectory {
    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True if there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Positions (translation parts).
    pub fn positions(&self) -> Vec<Vector3<f64>> {
        self.poses
            .iter()
            .map(|p| p.fixed_view::<3, 1>(0, 3).into_owned())
            .collect()
    }

    /// Keeps the poses at `ids`, in that order.
    pub fn reduce_to_ids(&self, ids: &[usize]) -> Self {
        Self {
            stamps: self
                .stamps
                .as_ref()
                .map(|s| ids.iter().map(|&i| s[i]).collect()),
            poses: ids.iter().map(|&i| self.poses[i]).collect(),
        }
    }
}

fn pose_from_xyz_quat(xyz: [f64; 3], q_wxyz: [f64; 4]) -> Matrix4<f64> {
    let q =
        UnitQuaternion::new_normalize(Quaternion::new(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]));
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&q.to_rotation_matrix().into_inner());
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::from(xyz));
    m
}

fn parse_row(
    path: &Path,
    line_no: usize,
    line: &str,
    sep: &[char],
    want: usize,
) -> Result<Vec<f64>, EvalError> {
    let vals: Result<Vec<f64>, _> = line
        .split(sep)
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(str::parse::<f64>)
        .collect();
    let vals = vals.map_err(|e| EvalError::Parse {
        path: path.display().to_string(),
        line: line_no,
        reason: e.to_string(),
    })?;
    if vals.len() < want {
        return Err(EvalError::Parse {
            path: path.display().to_string(),
            line: line_no,
            reason: format!("expected at least {want} numbers, found {}", vals.len()),
        });
    }
    Ok(vals)
}

fn rows(path: &Path, sep: &[char], want: usize) -> Result<Vec<Vec<f64>>, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|e| EvalError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        out.push(parse_row(path, k + 1, l, sep, want)?);
    }
    if out.is_empty() {
        return Err(EvalError::Empty(path.display().to_string()));
    }
    Ok(out)
}

/// Reads a TUM trajectory file.
pub fn read_tum(path: &Path) -> Result<Trajectory, EvalError> {
    let rows = rows(path, &[' ', '\t'], 8)?;
    Ok(Trajectory {
        stamps: Some(rows.iter().map(|r| r[0]).collect()),
        poses: rows
            .iter()
            .map(|r| pose_from_xyz_quat([r[1], r[2], r[3]], [r[7], r[4], r[5], r[6]]))
            .collect(),
    })
}

/// Reads a KITTI pose file (12 values per row).
pub fn read_kitti(path: &Path) -> Result<Trajectory, EvalError> {
    let rows = rows(path, &[' ', '\t'], 12)?;
    let poses = rows
        .iter()
        .map(|r| {
            let mut m = Matrix4::identity();
            for i in 0..3 {
                for j in 0..4 {
                    m[(i, j)] = r[4 * i + j];
                }
            }
            m
        })
        .collect();
    Ok(Trajectory {
        stamps: None,
        poses,
    })
}

/// Reads an EuRoC ASL ground-truth csv (stamps in ns → s; quaternion w first).
pub fn read_euroc_csv(path: &Path) -> Result<Trajectory, EvalError> {
    let rows = rows(path, &[','], 8)?;
    Ok(Trajectory {
        stamps: Some(rows.iter().map(|r| r[0] / 1e9).collect()),
        poses: rows
            .iter()
            .map(|r| pose_from_xyz_quat([r[1], r[2], r[3]], [r[4], r[5], r[6], r[7]]))
            .collect(),
    })
}
