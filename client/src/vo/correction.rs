//! Applying a loop-closure correction to the odometry state (DPV-SLAM's `lc_callback`).
//!
//! The server returns, for keyframes the client sent, a corrected `world_from_camera` pose and a
//! Sim(3) scale s. DPV-SLAM sets the corrected poses (scale dropped from the pose) and divides the
//! patches' inverse depths by s (structure × s). Keyframes newer than the newest corrected one
//! (the optimisation window) are moved rigidly with it: with anchor a (old pose W_a, new W'_a)
//! and a newer keyframe b, `a_from_b` = W_a⁻¹·W_b keeps its rotation, its translation is scaled by
//! s, and W'_b = W'_a·a_from_b'; b's inverse depths are divided by s as well. Stored relative
//! motions of removed frames get their translation scaled by the s of the keyframe they refer to
//! (DPV-SLAM `_rescale_deltas`), on both sides for a removed keyframe.
//!
//! The server computes a correction from the pose it was sent. When the odometry has moved that
//! keyframe since (the proximity loop closure's global bundle adjustment moves old keyframes), a
//! correction that names that `reference` pose is applied as the world Sim(3) C that takes the
//! reference to the server's pose, to the keyframe's current pose:
//! R' = R_c·R_cur and t' = t_srv + s·R_c·(t_cur − t_ref), with R_c = R_srv·R_refᵀ
//! (`world_from_camera` rotations R, camera centres t). A keyframe still at its reference gets
//! the server's pose exactly.

use loopd_geometry::SE3;

use super::odometry::Odometry;

/// A corrected keyframe pose from the server.
#[derive(Debug, Clone, Copy)]
pub struct KeyframeCorrection {
    /// Frame id of the keyframe (as in [`super::StableKeyframe::frame_id`]).
    pub frame_id: usize,
    /// Corrected `world_from_camera`.
    pub world_from_camera: SE3,
    /// Sim(3) scale of the correction (1 = rigid).
    pub scale: f64,
    /// The `world_from_camera` the server's correction starts from (the pose sent, or the last
    /// correction applied); `None`: set the server's pose as it is.
    pub reference: Option<SE3>,
}

impl KeyframeCorrection {
    /// The corrected `world_from_camera` of a keyframe now at `current` (module docs).
    pub fn target(&self, current: &SE3) -> SE3 {
        let Some(r) = self.reference else {
            return self.world_from_camera;
        };
        let s = if self.scale > 0.0 && self.scale.is_finite() {
            self.scale
        } else {
            1.0
        };
        let rc = self.world_from_camera.rotation * r.rotation.inverse();
        SE3::from_parts(
            rc * current.rotation,
            self.world_from_camera.translation + rc * (current.translation - r.translation) * s,
        )
    }
}

fn scaled(p: &SE3, s: f64) -> SE3 {
    SE3::from_parts(p.rotation, p.translation * s)
}

impl Odometry {
    /// Apply corrections (DPV-SLAM callback). Unknown frame ids are ignored; returns how many
    /// keyframes of the graph were changed.
    pub fn apply_corrections(&mut self, corrections: &[KeyframeCorrection]) -> usize {
        let mut changed = 0;
        let mut anchor: Option<(usize, SE3, SE3, f64)> = None; // (graph idx, old W, new W, s)
        let by_id: std::collections::HashMap<usize, &KeyframeCorrection> =
            corrections.iter().map(|c| (c.frame_id, c)).collect();
        for (i, kf) in self.kfs.iter_mut().enumerate() {
            if let Some(c) = by_id.get(&kf.frame_id) {
                let old = kf.camera_from_world.inverse();
                let new = c.target(&old);
                kf.camera_from_world = new.inverse();
                if c.scale > 0.0 && c.scale.is_finite() {
                    kf.patches.iter_mut().for_each(|p| p.inv_depth /= c.scale);
                }
                changed += 1;
                if anchor.is_none_or(|a| a.0 < i) {
                    anchor = Some((i, old, new, c.scale));
                }
            }
        }
        let Some((ai, old_a, new_a, s)) = anchor else {
            return changed;
        };
        let s = if s > 0.0 && s.is_finite() { s } else { 1.0 };
        for kf in &mut self.kfs[ai + 1..] {
            if by_id.contains_key(&kf.frame_id) {
                continue;
            }
            let a_from_b = old_a.inverse() * kf.camera_from_world.inverse();
            kf.camera_from_world = (new_a * scaled(&a_from_b, s)).inverse();
            kf.patches.iter_mut().for_each(|p| p.inv_depth /= s);
            changed += 1;
        }
        // Relative motions of removed frames: scale by the s of the keyframe they finally refer to.
        let scale_of =
            |mut id: usize, deltas: &std::collections::HashMap<usize, super::odometry::Delta>| {
                while let Some(d) = deltas.get(&id) {
                    id = d.ref_frame_id;
                }
                by_id
                    .get(&id)
                    .map(|c| c.scale)
                    .filter(|s| *s > 0.0 && s.is_finite())
            };
        let keys: Vec<usize> = self.deltas.keys().copied().collect();
        let newest_anchor_id = self.kfs[ai].frame_id;
        for id in keys {
            let d = self.deltas[&id];
            let s_ref =
                scale_of(d.ref_frame_id, &self.deltas).or((id > newest_anchor_id).then_some(s));
            let s_next = d.next.and_then(|(nid, _, _)| {
                scale_of(nid, &self.deltas).or((nid > newest_anchor_id).then_some(s))
            });
            if let Some(d) = self.deltas.get_mut(&id) {
                if let Some(sr) = s_ref {
                    d.frame_from_ref = scaled(&d.frame_from_ref, sr);
                }
                if let (Some(sn), Some(next)) = (s_next, d.next.as_mut()) {
                    next.1 = scaled(&next.1, sn);
                }
            }
        }
        changed
    }
}
