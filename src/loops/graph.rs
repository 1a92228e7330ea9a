//! Building the Sim(3) pose graph of a map from what clients sent, and reading trajectories
//! back out of it. No I/O.
//!
//! # Odometry edges
//! A client may apply the server's corrections to its own odometry (`loopd-client run` does);
//! from then on it reports poses in the corrected frame and says so with
//! `Keyframe.applied_revision`. The measured motion between consecutive keyframes `k−1`, `k` of
//! a session is therefore
//!
//! `z_k = Sim3(Ĉ_{k−1}, ŝ_{k−1})⁻¹ · Sim3(C_k, σ_k)`
//!
//! with `C_k` the client pose (`world_from_camera`) of `k` and `σ_k` its client scale, and
//! `(Ĉ_{k−1}, ŝ_{k−1})` the pose and scale that keyframe `k−1` has in revision `r_k` (the
//! revision the client had applied when it computed `C_k`) if `r_k ≠ r_{k−1}` and revision `r_k`
//! holds `k−1`, else `(C_{k−1}, σ_{k−1})`. A client that applies a correction moves its older
//! keyframes to the revision's poses and scales their depths by `ŝ`, so its new keyframes carry
//! unit scale in the corrected frame (`σ = 1`); this formula then measures exactly the motion the
//! odometry made, without counting the correction twice. A client that never applies
//! corrections sends revision 0 and `z_k = C_{k−1}⁻¹·C_k`.
//!
//! A `PoseUpdate` (the client's bundle adjustment moved keyframes it had sent) replaces `C_k` and
//! `r_k`, and sets `σ_k` to the scale the client had applied to `k` so far (the product of the
//! revisions' scale ratios; 1 for a keyframe no revision scaled): the client pose is then in
//! revision `r_k`'s frame with `k`'s depths × `σ_k`, which is what `Sim3(C_k, σ_k)` says. Two
//! keyframes updated together give `z_k = Sim3(C_{k−1}, σ_{k−1})⁻¹·Sim3(C_k, σ_k)`, the adjusted
//! odometry in the units the keyframes were first sent in.
//!
//! # Poses of keyframes newer than the latest optimisation
//! They follow their predecessor by the odometry: `T_k = T_{k−1}·z_k`.

use loopd_geometry::{SE3, Sim3};

/// What the store holds about one keyframe's odometry.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeOdometry {
    /// The client's id.
    pub keyframe_id: u64,
    /// Capture time, seconds.
    pub timestamp: f64,
    /// Latest client pose, world_from_camera.
    pub client: SE3,
    /// Revision the client had applied when it computed `client` (0: none).
    pub applied_revision: u64,
    /// Scale the client had applied to the keyframe's depths when it computed `client` (1:
    /// none; set by pose updates, module docs).
    pub scale: f64,
}

impl KeyframeOdometry {
    /// The client pose with the client's scale, `Sim3(C_k, σ_k)`.
    fn client_sim3(&self) -> Sim3 {
        Sim3::from_parts(self.client.rotation, self.client.translation, self.scale)
    }
}

/// The odometry relatives `z_k` (`k−1 ← k`, i.e. `(k−1)_from_k`) of consecutive keyframes, in
/// order; `revision_pose(r, id)` returns keyframe `id`'s Sim(3) pose in revision `r`.
pub fn odometry_relatives(
    kfs: &[KeyframeOdometry],
    revision_pose: &dyn Fn(u64, u64) -> Option<Sim3>,
) -> Vec<Sim3> {
    kfs.windows(2)
        .map(|w| {
            let (a, b) = (&w[0], &w[1]);
            let from = if b.applied_revision != a.applied_revision && b.applied_revision > 0 {
                revision_pose(b.applied_revision, a.keyframe_id).unwrap_or_else(|| a.client_sim3())
            } else {
                a.client_sim3()
            };
            from.inverse().compose(&b.client_sim3())
        })
        .collect()
}

/// Poses of every keyframe: the optimised pose where `optimised[k]` is set, else the previous
/// keyframe's pose composed with the odometry (keyframes before the first optimised one take
/// their client pose and scale).
pub fn chain(
    kfs: &[KeyframeOdometry],
    relatives: &[Sim3],
    optimised: &[Option<Sim3>],
) -> Vec<Sim3> {
    let mut out: Vec<Sim3> = Vec::with_capacity(kfs.len());
    // Before the first optimised keyframe the chain *is* the client poses: return them exactly
    // (composing relatives would add rounding).
    let mut anchored = false;
    for (k, kf) in kfs.iter().enumerate() {
        let pose = match (optimised.get(k).copied().flatten(), out.last()) {
            (Some(p), _) => {
                anchored = true;
                p
            }
            (None, Some(prev)) if anchored => prev.compose(&relatives[k - 1]),
            _ => kf.client_sim3(),
        };
        out.push(pose);
    }
    out
}

/// [`chain`] with `latest` (keyframe id → pose in the newest revision) as the optimised poses:
/// every keyframe's current pose.
pub fn current_poses(
    kfs: &[KeyframeOdometry],
    relatives: &[Sim3],
    latest: &std::collections::HashMap<u64, Sim3>,
) -> Vec<Sim3> {
    let optimised: Vec<Option<Sim3>> = kfs
        .iter()
        .map(|k| latest.get(&k.keyframe_id).copied())
        .collect();
    chain(kfs, relatives, &optimised)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn se3(x: f64, yaw: f64) -> SE3 {
        SE3::from_parts(
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            Vector3::new(x, 0.5 * x, 0.0),
        )
    }

    fn kf(id: u64, p: SE3, rev: u64) -> KeyframeOdometry {
        KeyframeOdometry {
            keyframe_id: id,
            timestamp: id as f64,
            client: p,
            applied_revision: rev,
            scale: 1.0,
        }
    }

    fn close(a: &Sim3, b: &Sim3) -> bool {
        a.inverse().compose(b).log().norm() < 1e-9
    }

    #[test]
    fn without_revisions_the_chain_reproduces_the_client_poses() {
        let kfs: Vec<_> = (0..5)
            .map(|i| kf(i, se3(i as f64, 0.1 * i as f64), 0))
            .collect();
        let rel = odometry_relatives(&kfs, &|_, _| None);
        let poses = chain(&kfs, &rel, &[]);
        for (p, k) in poses.iter().zip(&kfs) {
            assert!(close(p, &Sim3::from_se3(&k.client)));
        }
    }

    #[test]
    fn a_client_that_applied_a_correction_does_not_count_it_twice() {
        // True motion: the client's uncorrected odometry. The server corrects keyframes 0..=2 by a
        // Sim(3) G (revision 1). The client applies it: its later poses are G-corrected, with unit
        // scale in the corrected frame, and it sends applied_revision = 1.
        let odo: Vec<SE3> = (0..6).map(|i| se3(i as f64, 0.2 * i as f64)).collect();
        let g = Sim3::exp(&loopd_geometry::Vector7::from_column_slice(&[
            0.3, -0.1, 0.2, 0.01, 0.02, -0.05, 0.2,
        ]));
        let s = g.scale;
        let rev1: Vec<Sim3> = odo[..3]
            .iter()
            .map(|p| g.compose(&Sim3::from_se3(p)))
            .collect();
        // Client frame after correction: pose of keyframe 2 is rev1[2] as SE3, depths × s; a
        // motion d (odometry units) becomes d with translation × s in the corrected frame.
        let a2 = rev1[2].to_se3();
        let mut kfs: Vec<_> = (0..3).map(|i| kf(i, odo[i as usize], 0)).collect();
        for i in 3..6 {
            let d = odo[2].inverse().compose(&odo[i]);
            let d_s = SE3::from_parts(d.rotation, d.translation * s);
            kfs.push(kf(i as u64, a2.compose(&d_s), 1));
        }
        let rev_pose = |r: u64, id: u64| (r == 1 && id < 3).then(|| rev1[id as usize]);
        let rel = odometry_relatives(&kfs, &rev_pose);
        // Every relative equals the true odometry motion, i.e. (uncorrected) C_{k-1}⁻¹ C_k.
        for k in 1..6 {
            let truth = Sim3::from_se3(&odo[k - 1].inverse().compose(&odo[k]));
            // For k ≥ 3 the measured motion carries the client's unit change (1/s).
            let got = rel[k - 1];
            if k == 3 {
                let expect = truth.compose(&Sim3::from_parts(
                    UnitQuaternion::identity(),
                    Vector3::zeros(),
                    1.0 / s,
                ));
                assert!(close(&got, &expect), "k={k}");
            } else if k > 3 {
                let d = odo[k - 1].inverse().compose(&odo[k]);
                let expect = Sim3::from_se3(&SE3::from_parts(d.rotation, d.translation * s));
                assert!(close(&got, &expect), "k={k}");
            } else {
                assert!(close(&got, &truth), "k={k}");
            }
        }
        // Chaining from the revision gives the corrected camera poses G·odo for every keyframe
        // (rotation and camera centre; the scale of newer nodes is the client's new unit, 1).
        let optimised: Vec<Option<Sim3>> = (0..6).map(|k| (k < 3).then(|| rev1[k])).collect();
        let poses = chain(&kfs, &rel, &optimised);
        for k in 0..6 {
            let expect = g.compose(&Sim3::from_se3(&odo[k]));
            assert!(
                (poses[k].translation - expect.translation).norm() < 1e-9,
                "k={k}"
            );
            assert!(poses[k].rotation.angle_to(&expect.rotation) < 1e-9, "k={k}");
        }
    }
    /// After a correction (revision 1, Sim(3) G with scale s on keyframes 0..=2) the client's
    /// bundle adjustment moves every keyframe it sent (0..=5) and it updates them all with
    /// revision 1 and the scale it applied to each (s for 0..=2, 1 for 3..=5, sent after the
    /// correction). When revision 1's poses agree with the updated ones, the chain from them gives
    /// back exactly the updated poses, scale included: the server's next correction is the
    /// identity, the adjustment is not counted twice. Without the client scale (`σ = 1` for all),
    /// the edge from keyframe 2 to 3 would be s times too long.
    #[test]
    fn pose_updates_in_a_corrected_frame_chain_back_to_themselves() {
        let g = Sim3::exp(&loopd_geometry::Vector7::from_column_slice(&[
            0.3, -0.1, 0.2, 0.01, 0.02, -0.05, 0.2,
        ]));
        let s = g.scale;
        // The adjusted poses in the corrected frame (any poses will do).
        let updated: Vec<SE3> = (0..6)
            .map(|i| se3(0.7 * i as f64, -0.15 * i as f64))
            .collect();
        let kfs: Vec<KeyframeOdometry> = (0..6)
            .map(|i| KeyframeOdometry {
                scale: if i < 3 { s } else { 1.0 },
                ..kf(i as u64, updated[i], 1)
            })
            .collect();
        let rev1 = |k: usize| Sim3::from_parts(updated[k].rotation, updated[k].translation, s);
        let rev_pose = |r: u64, id: u64| (r == 1 && id < 3).then(|| rev1(id as usize));
        let rel = odometry_relatives(&kfs, &rev_pose);
        let optimised: Vec<Option<Sim3>> = (0..6).map(|k| (k < 3).then(|| rev1(k))).collect();
        let poses = chain(&kfs, &rel, &optimised);
        for k in 0..6 {
            let expect = kfs[k].client_sim3();
            assert!(close(&poses[k], &expect), "k={k}");
        }
        // The counter-example: unit client scales put keyframe 3 s× farther from keyframe 2.
        let unit: Vec<KeyframeOdometry> = kfs
            .iter()
            .map(|k| KeyframeOdometry {
                scale: 1.0,
                ..k.clone()
            })
            .collect();
        let poses = chain(&unit, &odometry_relatives(&unit, &rev_pose), &optimised);
        let d_expect = (updated[3].translation - updated[2].translation).norm();
        let d_got = (poses[3].translation - poses[2].translation).norm();
        assert!(
            (d_got / d_expect - s).abs() < 1e-9,
            "{d_got} vs {d_expect}, s = {s}"
        );
    }
}
