//! DPVO's damped constant-velocity motion model (`MOTION_MODEL: DAMPED_LINEAR`).
//!
//! With the two latest keyframe poses P1 = T_{n−1}, P2 = T_{n−2} (`camera_from_world`) and the
//! time-step ratio fac = (t_new − t_{n−1}) / (t_{n−1} − t_{n−2}), the new pose is
//! T_new = Exp(damping · fac · Log(P1·P2⁻¹)) · P1.

use loopd_geometry::SE3;

/// Predict the pose of a new frame at time `t_new` from the two previous ones.
pub fn predict(p1: &SE3, t1: f64, p2: &SE3, t2: f64, t_new: f64, damping: f64) -> SE3 {
    let dt = t1 - t2;
    let fac = if dt > 0.0 { (t_new - t1) / dt } else { 1.0 };
    let xi = (p1 * &p2.inverse()).log() * (damping * fac);
    SE3::exp(&xi) * *p1
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector6;

    /// Constant motion at equal time steps: the prediction covers half (the damping) of the last
    /// step; with doubled time step, a full step.
    #[test]
    fn damped_constant_velocity() {
        let step = SE3::exp(&Vector6::new(0.02, -0.01, 0.03, 0.01, 0.02, -0.015));
        let p2 = SE3::exp(&Vector6::new(0.3, 0.1, -0.2, 0.1, 0.0, 0.2));
        let p1 = step * p2;
        let half = SE3::exp(&(step.log() * 0.5));
        let pred = predict(&p1, 1.0, &p2, 0.9, 1.1, 0.5);
        let err = (pred * (half * p1).inverse()).log().norm();
        assert!(err < 1e-12, "{err}");
        let pred2 = predict(&p1, 1.0, &p2, 0.9, 1.2, 0.5);
        let err2 = (pred2 * (step * p1).inverse()).log().norm();
        assert!(err2 < 1e-12, "{err2}");
        // No motion predicts no motion.
        let still = predict(&p2, 1.0, &p2, 0.9, 1.1, 0.5);
        assert!((still * p2.inverse()).log().norm() < 1e-12);
    }
}
