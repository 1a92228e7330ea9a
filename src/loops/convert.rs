//! Conversions between the domain's wire-shaped poses and the geometry crate's groups.

use loopd_geometry::{SE3, Sim3};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::domain::{Pose, Sim3Pose};

/// A domain pose as an SE(3).
pub fn se3(p: &Pose) -> SE3 {
    let [x, y, z, qx, qy, qz, qw] = p.to_array();
    SE3::from_parts(
        UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)),
        Vector3::new(x, y, z),
    )
}

/// An SE(3) as a domain pose.
pub fn pose(t: &SE3) -> Pose {
    let q = t.rotation.quaternion();
    Pose::from_array([
        t.translation.x,
        t.translation.y,
        t.translation.z,
        q.i,
        q.j,
        q.k,
        q.w,
    ])
}

/// A domain Sim(3) pose as a Sim(3).
pub fn sim3(p: &Sim3Pose) -> Sim3 {
    let t = se3(&p.pose);
    Sim3::from_parts(t.rotation, t.translation, p.scale)
}

/// A Sim(3) as a domain Sim(3) pose.
pub fn sim3_pose(s: &Sim3) -> Sim3Pose {
    Sim3Pose {
        pose: pose(&s.to_se3()),
        scale: s.scale,
    }
}
