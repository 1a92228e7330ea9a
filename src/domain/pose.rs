//! Poses as the service takes and returns them: `a_from_b` rigid and similarity transforms.

use serde::{Deserialize, Serialize};

/// A rigid-body pose `a_from_b`: `p_a = R(q) p_b + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Translation `[tx, ty, tz]`.
    pub translation: [f64; 3],
    /// Unit quaternion `[qx, qy, qz, qw]` (scalar last).
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// The seven numbers `tx ty tz qx qy qz qw`, as TUM writes them.
    pub fn to_array(&self) -> [f64; 7] {
        let [tx, ty, tz] = self.translation;
        let [qx, qy, qz, qw] = self.rotation_xyzw;
        [tx, ty, tz, qx, qy, qz, qw]
    }

    /// From `tx ty tz qx qy qz qw`.
    pub fn from_array(v: [f64; 7]) -> Self {
        Pose {
            translation: [v[0], v[1], v[2]],
            rotation_xyzw: [v[3], v[4], v[5], v[6]],
        }
    }
}

/// A Sim(3) transform `a_from_b`: `p_a = s R p_b + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sim3Pose {
    /// Rotation and translation.
    pub pose: Pose,
    /// Scale.
    pub scale: f64,
}
