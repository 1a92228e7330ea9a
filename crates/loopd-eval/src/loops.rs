//! Loop closures judged against ground truth (`loopd eval loops`).
//!
//! A loop says where the query keyframe's camera sits in the matched keyframe's camera frame: the
//! measured Sim(3) `match_from_query`, `p_match = s R p_query + t`. With ground-truth poses
//! `world_from_camera` (TUM convention) of both keyframes, found by nearest timestamp, the true
//! relative pose is
//!
//! ```text
//! GT match_from_query = GT(world_from_match)⁻¹ · GT(world_from_query)
//! ```
//!
//! and a loop is **true** when both
//! - the rotation error, the angle of `R_measᵀ · R_gt` (degrees), is at most `max_rot_deg`, and
//! - the translation error `‖S · t_meas − t_gt‖` (metres) is at most `max_trans_m`,
//!
//! where `S` converts the estimate's units into metres (1 for metric odometry; for monocular runs
//! the Sim(3) alignment scale of the ATE). The measured Sim(3) scale `s` does not enter the
//! verdict: it is the relative scale drift between the two keyframes, not a length.
//!
//! Loops with status `rejected` are never judged. A loop whose keyframe has no timestamp in the
//! given trajectories, or no ground-truth pose within `t_max_diff`, is `unmatched`; one without a
//! measured transform is `unmeasured`.

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use nalgebra::{Matrix3, Matrix4, Quaternion, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::associate::matching_time_indices;
use crate::trajectory::Trajectory;

/// A rigid pose as the server writes it: `p_a = R(q) p_b + t`, quaternion scalar last.
///
/// Accepts both wire shapes, `{tx,ty,tz,qx,qy,qz,qw}` and
/// `{translation:[x,y,z], rotation_xyzw:[x,y,z,w]}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "WirePose")]
pub struct ServerPose {
    /// Translation `[tx, ty, tz]` (estimate units).
    pub translation: [f64; 3],
    /// Unit quaternion `[qx, qy, qz, qw]`.
    pub rotation_xyzw: [f64; 4],
}

#[derive(Deserialize)]
#[serde(untagged)]
enum WirePose {
    Flat {
        tx: f64,
        ty: f64,
        tz: f64,
        qx: f64,
        qy: f64,
        qz: f64,
        qw: f64,
    },
    Arrays {
        translation: [f64; 3],
        rotation_xyzw: [f64; 4],
    },
}

impl From<WirePose> for ServerPose {
    fn from(w: WirePose) -> Self {
        match w {
            WirePose::Flat {
                tx,
                ty,
                tz,
                qx,
                qy,
                qz,
                qw,
            } => ServerPose {
                translation: [tx, ty, tz],
                rotation_xyzw: [qx, qy, qz, qw],
            },
            WirePose::Arrays {
                translation,
                rotation_xyzw,
            } => ServerPose {
                translation,
                rotation_xyzw,
            },
        }
    }
}

impl ServerPose {
    /// The rotation, normalised.
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        let [x, y, z, w] = self.rotation_xyzw;
        UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z))
    }
}

/// A Sim(3) `a_from_b` as the server writes it: `p_a = s R p_b + t`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ServerSim3 {
    /// Rotation and translation.
    pub pose: ServerPose,
    /// Scale `s`.
    pub scale: f64,
}

/// One loop of `GET /v1/sessions/{id}/loops`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ServerLoop {
    /// Server-assigned id.
    pub id: u64,
    /// Session of the query keyframe.
    pub session_id: String,
    /// Query (newer) keyframe.
    pub query_keyframe_id: u64,
    /// Session of the matched keyframe.
    pub match_session_id: String,
    /// Matched (older) keyframe.
    pub match_keyframe_id: u64,
    /// Measured `match_from_query`, if estimated.
    pub match_from_query: Option<ServerSim3>,
    /// RANSAC inliers.
    #[serde(default)]
    pub inliers: u32,
    /// Place-recognition similarity.
    #[serde(default)]
    pub similarity: f64,
    /// `accepted`, `rejected`, `downweighted` or `outlier`.
    pub status: String,
    /// Why it was rejected.
    #[serde(default)]
    pub reason: String,
}

/// The body of `GET /v1/sessions/{id}/loops`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ServerLoops {
    /// The session asked for.
    #[serde(default)]
    pub session_id: String,
    /// Its loops.
    pub loops: Vec<ServerLoop>,
}

/// One keyframe pose of `GET /v1/sessions/{id}/trajectory` (only what the judge needs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ServerKeyframePose {
    /// The client's keyframe id.
    pub keyframe_id: u64,
    /// Capture time (s).
    pub timestamp: f64,
}

/// The body of `GET /v1/sessions/{id}/trajectory` (JSON form).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ServerTrajectory {
    /// The session.
    pub session_id: String,
    /// Keyframe poses.
    pub poses: Vec<ServerKeyframePose>,
}

/// Capture times (s) of keyframes, keyed by `(session_id, keyframe_id)`.
pub type KeyframeStamps = HashMap<(String, u64), f64>;

impl ServerTrajectory {
    /// Adds this session's keyframe timestamps to `stamps`.
    pub fn add_stamps(&self, stamps: &mut KeyframeStamps) {
        for p in &self.poses {
            stamps.insert((self.session_id.clone(), p.keyframe_id), p.timestamp);
        }
    }
}

/// Thresholds of the judge.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LoopThresholds {
    /// Metres per estimate unit, `S`.
    pub scale: f64,
    /// Largest |Δt| (s) between a keyframe and its ground-truth pose.
    pub t_max_diff: f64,
    /// Largest translation error (m) of a true loop.
    pub max_trans_m: f64,
    /// Largest rotation error (degrees) of a true loop.
    pub max_rot_deg: f64,
}

impl Default for LoopThresholds {
    fn default() -> Self {
        Self {
            scale: 1.0,
            t_max_diff: 0.02,
            max_trans_m: 0.10,
            max_rot_deg: 10.0,
        }
    }
}

/// The verdict on one loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Within both thresholds of the ground truth.
    True,
    /// Outside at least one threshold.
    False,
    /// A keyframe has no timestamp or no ground-truth pose within `t_max_diff`.
    Unmatched,
    /// The loop carries no measured transform.
    Unmeasured,
}

impl Verdict {
    /// The name used in JSON and tables: `true`, `false`, `unmatched`, `unmeasured`.
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::True => "true",
            Verdict::False => "false",
            Verdict::Unmatched => "unmatched",
            Verdict::Unmeasured => "unmeasured",
        }
    }
}

/// One judged loop.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LoopJudgement {
    /// Loop id.
    pub id: u64,
    /// Server status.
    pub status: String,
    /// Query keyframe `(session, id)`.
    pub query: (String, u64),
    /// Matched keyframe `(session, id)`.
    pub matched: (String, u64),
    /// RANSAC inliers.
    pub inliers: u32,
    /// Place-recognition similarity.
    pub similarity: f64,
    /// Measured Sim(3) scale `s`, if measured.
    pub measured_scale: Option<f64>,
    /// `‖S·t_meas − t_gt‖` (m), if judged.
    pub trans_err_m: Option<f64>,
    /// Angle of `R_measᵀ R_gt` (degrees), if judged.
    pub rot_err_deg: Option<f64>,
    /// `‖t_gt‖`, the true distance between the two cameras (m), if matched.
    pub gt_distance_m: Option<f64>,
    /// Verdict.
    pub verdict: Verdict,
}

/// Counts and per-loop verdicts.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LoopReport {
    /// Thresholds used.
    pub thresholds: LoopThresholds,
    /// Loops in the input, all statuses.
    pub total: usize,
    /// Rejected loops (not judged).
    pub rejected: usize,
    /// Judged loops with status `accepted`.
    pub accepted: usize,
    /// Judged loops with status `downweighted`.
    pub downweighted: usize,
    /// Judged loops with status `outlier`.
    pub outlier: usize,
    /// Judged loops with any other status.
    pub other_status: usize,
    /// True loops.
    pub true_loops: usize,
    /// False loops.
    pub false_loops: usize,
    /// False loops among the `accepted` ones.
    pub false_accepted: usize,
    /// Loops whose keyframes have no timestamp or ground-truth pose.
    pub unmatched: usize,
    /// Loops without a measured transform.
    pub unmeasured: usize,
    /// One entry per judged (non-rejected) loop, in input order.
    pub loops: Vec<LoopJudgement>,
}

/// Nearest ground-truth pose to `t`, within `max_diff` (evo's nearest-stamp rule).
fn gt_pose_at(gt: &Trajectory, t: f64, max_diff: f64) -> Option<Matrix4<f64>> {
    let stamps = gt.stamps.as_ref()?;
    let (_, j) = matching_time_indices(&[t], stamps, max_diff, 0.0);
    j.first().map(|&k| gt.poses[k])
}

fn rotation_of(m: &Matrix4<f64>) -> UnitQuaternion<f64> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r))
}

/// Ground-truth `match_from_query = world_from_match⁻¹ · world_from_query` (rigid, metres).
pub fn gt_match_from_query(
    world_from_match: &Matrix4<f64>,
    world_from_query: &Matrix4<f64>,
) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let r_wm = rotation_of(world_from_match);
    let r_wq = rotation_of(world_from_query);
    let t_wm: Vector3<f64> = world_from_match.fixed_view::<3, 1>(0, 3).into_owned();
    let t_wq: Vector3<f64> = world_from_query.fixed_view::<3, 1>(0, 3).into_owned();
    // (R_wm, t_wm)⁻¹ (R_wq, t_wq) = (R_wmᵀ R_wq, R_wmᵀ (t_wq − t_wm)).
    let r_mq = r_wm.inverse() * r_wq;
    let t_mq = r_wm.inverse_transform_vector(&(t_wq - t_wm));
    (r_mq, t_mq)
}

/// Judges every non-rejected loop against the ground truth `gt` (TUM `world_from_camera`).
///
/// `stamps` gives each keyframe's capture time; see the module docs for the rule.
pub fn judge_loops(
    gt: &Trajectory,
    stamps: &KeyframeStamps,
    loops: &[ServerLoop],
    thr: &LoopThresholds,
) -> LoopReport {
    let mut rep = LoopReport {
        thresholds: *thr,
        total: loops.len(),
        rejected: 0,
        accepted: 0,
        downweighted: 0,
        outlier: 0,
        other_status: 0,
        true_loops: 0,
        false_loops: 0,
        false_accepted: 0,
        unmatched: 0,
        unmeasured: 0,
        loops: Vec::new(),
    };
    for l in loops {
        match l.status.as_str() {
            "rejected" => {
                rep.rejected += 1;
                continue;
            }
            "accepted" => rep.accepted += 1,
            "downweighted" => rep.downweighted += 1,
            "outlier" => rep.outlier += 1,
            _ => rep.other_status += 1,
        }
        let query = (l.session_id.clone(), l.query_keyframe_id);
        let matched = (l.match_session_id.clone(), l.match_keyframe_id);
        let gt_q = stamps
            .get(&query)
            .and_then(|&t| gt_pose_at(gt, t, thr.t_max_diff));
        let gt_m = stamps
            .get(&matched)
            .and_then(|&t| gt_pose_at(gt, t, thr.t_max_diff));
        let gt_rel = match (gt_m, gt_q) {
            (Some(m), Some(q)) => Some(gt_match_from_query(&m, &q)),
            _ => None,
        };
        let mut j = LoopJudgement {
            id: l.id,
            status: l.status.clone(),
            query,
            matched,
            inliers: l.inliers,
            similarity: l.similarity,
            measured_scale: l.match_from_query.map(|m| m.scale),
            trans_err_m: None,
            rot_err_deg: None,
            gt_distance_m: gt_rel.map(|(_, t)| t.norm()),
            verdict: Verdict::Unmatched,
        };
        match (gt_rel, l.match_from_query) {
            (None, _) => rep.unmatched += 1,
            (Some(_), None) => {
                j.verdict = Verdict::Unmeasured;
                rep.unmeasured += 1;
            }
            (Some((r_gt, t_gt)), Some(meas)) => {
                let r_meas = meas.pose.rotation();
                let t_meas = Vector3::from(meas.pose.translation);
                let rot_err_deg = (r_meas.inverse() * r_gt).angle().to_degrees();
                let trans_err_m = (thr.scale * t_meas - t_gt).norm();
                let ok = rot_err_deg <= thr.max_rot_deg && trans_err_m <= thr.max_trans_m;
                j.rot_err_deg = Some(rot_err_deg);
                j.trans_err_m = Some(trans_err_m);
                if ok {
                    j.verdict = Verdict::True;
                    rep.true_loops += 1;
                } else {
                    j.verdict = Verdict::False;
                    rep.false_loops += 1;
                    if l.status == "accepted" {
                        rep.false_accepted += 1;
                    }
                }
            }
        }
        rep.loops.push(j);
    }
    rep
}

/// Reads the server's trajectory JSON files and merges their keyframe timestamps.
pub fn read_stamps(paths: &[impl AsRef<Path>]) -> anyhow::Result<KeyframeStamps> {
    let mut stamps = KeyframeStamps::new();
    for p in paths {
        let p = p.as_ref();
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let t: ServerTrajectory = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a loopd trajectory JSON", p.display()))?;
        t.add_stamps(&mut stamps);
    }
    Ok(stamps)
}

/// Reads the server's loops JSON.
pub fn read_loops(path: &Path) -> anyhow::Result<ServerLoops> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a loopd loops JSON", path.display()))
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.prec$}"))
}

/// The report as a human-readable table.
pub fn format_table(rep: &LoopReport) -> String {
    let mut s = format!(
        "loops: {} total, {} rejected (not judged); judged: {} accepted, {} downweighted, {} outlier, {} other\n\
         verdict: {} true, {} false ({} of them accepted), {} unmatched timestamps, {} unmeasured\n\
         thresholds: {} m, {} deg, scale {} m/unit, t_max_diff {} s\n",
        rep.total,
        rep.rejected,
        rep.accepted,
        rep.downweighted,
        rep.outlier,
        rep.other_status,
        rep.true_loops,
        rep.false_loops,
        rep.false_accepted,
        rep.unmatched,
        rep.unmeasured,
        rep.thresholds.max_trans_m,
        rep.thresholds.max_rot_deg,
        rep.thresholds.scale,
        rep.thresholds.t_max_diff,
    );
    s.push_str(&format!(
        "{:>6} {:>12} {:>8} {:>8} {:>7} {:>6} {:>7} {:>9} {:>9} {:>9}  verdict\n",
        "id", "status", "query", "match", "inliers", "sim", "s", "t_err[m]", "r_err[°]", "gt_d[m]"
    ));
    for j in &rep.loops {
        s.push_str(&format!(
            "{:>6} {:>12} {:>8} {:>8} {:>7} {:>6.3} {:>7} {:>9} {:>9} {:>9}  {}\n",
            j.id,
            j.status,
            j.query.1,
            j.matched.1,
            j.inliers,
            j.similarity,
            fmt_opt(j.measured_scale, 3),
            fmt_opt(j.trans_err_m, 4),
            fmt_opt(j.rot_err_deg, 2),
            fmt_opt(j.gt_distance_m, 3),
            j.verdict.as_str(),
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const SESSION: &str = "s1";

    /// `world_from_camera` of a synthetic camera path: a circle of radius 1 m, yawing.
    fn gt_pose(k: usize) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let a = 0.3 * k as f64;
        let q = UnitQuaternion::from_euler_angles(0.1 * a.sin(), 0.05 * k as f64, a);
        (q, Vector3::new(a.cos(), a.sin(), 0.02 * k as f64))
    }

    fn gt_traj(n: usize) -> Trajectory {
        let mut poses = Vec::new();
        for k in 0..n {
            let (q, t) = gt_pose(k);
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&q.to_rotation_matrix().into_inner());
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
            poses.push(m);
        }
        Trajectory {
            stamps: Some((0..n).map(|k| k as f64 * 0.1).collect()),
            poses,
        }
    }

    /// Keyframe `k` lies at GT stamp `k·0.1 + 0.005` (inside the default 0.02 s).
    fn stamps(n: usize) -> KeyframeStamps {
        (0..n)
            .map(|k| ((SESSION.to_string(), k as u64), k as f64 * 0.1 + 0.005))
            .collect()
    }

    /// The true `match_from_query`, computed independently from quaternions, not matrices.
    fn true_rel(m: usize, q: usize) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let (r_m, t_m) = gt_pose(m);
        let (r_q, t_q) = gt_pose(q);
        (r_m.inverse() * r_q, r_m.inverse() * (t_q - t_m))
    }

    fn lp(
        id: u64,
        m: usize,
        q: usize,
        rel: Option<(UnitQuaternion<f64>, Vector3<f64>)>,
    ) -> ServerLoop {
        ServerLoop {
            id,
            session_id: SESSION.into(),
            query_keyframe_id: q as u64,
            match_session_id: SESSION.into(),
            match_keyframe_id: m as u64,
            match_from_query: rel.map(|(r, t)| {
                let c = r.coords; // [x, y, z, w]
                ServerSim3 {
                    pose: ServerPose {
                        translation: [t.x, t.y, t.z],
                        rotation_xyzw: [c.x, c.y, c.z, c.w],
                    },
                    scale: 1.0,
                }
            }),
            inliers: 50,
            similarity: 0.8,
            status: "accepted".into(),
            reason: String::new(),
        }
    }

    #[test]
    fn true_false_and_rotated_loops() {
        let gt = gt_traj(20);
        let st = stamps(20);
        let (r, t) = true_rel(2, 15);
        // Off by 0.3 m along a unit direction.
        let dir = Vector3::new(1.0, 2.0, -2.0) / 3.0;
        // Rotated by 15° about an arbitrary axis, applied on the right.
        let r15 = UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(Vector3::new(0.3, -1.0, 0.5)),
            15f64.to_radians(),
        );
        let loops = vec![
            lp(1, 2, 15, Some((r, t))),
            lp(2, 2, 15, Some((r, t + 0.3 * dir))),
            lp(3, 2, 15, Some((r * r15, t))),
        ];
        let rep = judge_loops(&gt, &st, &loops, &LoopThresholds::default());
        assert_eq!(rep.accepted, 3);
        assert_eq!(
            (rep.true_loops, rep.false_loops, rep.false_accepted),
            (1, 2, 2)
        );
        let j = &rep.loops;
        assert_eq!(j[0].verdict, Verdict::True);
        assert!(j[0].trans_err_m.unwrap() < 1e-9 && j[0].rot_err_deg.unwrap() < 1e-6);
        assert_eq!(j[1].verdict, Verdict::False);
        assert!((j[1].trans_err_m.unwrap() - 0.3).abs() < 1e-9);
        assert!(j[1].rot_err_deg.unwrap() < 1e-6);
        assert_eq!(j[2].verdict, Verdict::False);
        assert!((j[2].rot_err_deg.unwrap() - 15.0).abs() < 1e-6);
        assert!(j[2].trans_err_m.unwrap() < 1e-9);
        // The true distance between the cameras, from the positions directly.
        let d = (gt_pose(15).1 - gt_pose(2).1).norm();
        assert!((j[0].gt_distance_m.unwrap() - d).abs() < 1e-12);
    }

    #[test]
    fn scale_converts_estimate_units_to_metres() {
        let gt = gt_traj(20);
        let st = stamps(20);
        let (r, t) = true_rel(3, 17);
        // The estimate is in units of 0.5 m: its translation is twice the metric one.
        let loops = vec![lp(1, 3, 17, Some((r, 2.0 * t)))];
        let metric = LoopThresholds::default();
        let rep = judge_loops(&gt, &st, &loops, &metric);
        assert_eq!(rep.loops[0].verdict, Verdict::False);
        assert!((rep.loops[0].trans_err_m.unwrap() - t.norm()).abs() < 1e-9);
        let half = LoopThresholds {
            scale: 0.5,
            ..metric
        };
        let rep = judge_loops(&gt, &st, &loops, &half);
        assert_eq!(rep.loops[0].verdict, Verdict::True);
        assert!(rep.loops[0].trans_err_m.unwrap() < 1e-9);
    }

    #[test]
    fn statuses_unmatched_and_unmeasured() {
        let gt = gt_traj(20);
        let mut st = stamps(20);
        // Keyframe 5 is 0.045 s from GT pose 5: unmatched at 0.02 s, matched at 0.05 s.
        st.insert((SESSION.into(), 5), 0.545);
        let rel = Some(true_rel(1, 10));
        let mut rejected = lp(1, 1, 10, rel);
        rejected.status = "rejected".into();
        let mut down = lp(2, 1, 10, rel);
        down.status = "downweighted".into();
        let mut outlier = lp(3, 1, 10, Some((true_rel(1, 10).0, Vector3::zeros())));
        outlier.status = "outlier".into();
        let far = lp(4, 5, 12, Some(true_rel(5, 12)));
        let no_stamp = lp(5, 1, 99, rel);
        let unmeasured = lp(6, 1, 10, None);
        let loops = vec![rejected, down, outlier, far, no_stamp, unmeasured];
        let rep = judge_loops(&gt, &st, &loops, &LoopThresholds::default());
        assert_eq!(rep.total, 6);
        assert_eq!(rep.rejected, 1);
        assert_eq!((rep.accepted, rep.downweighted, rep.outlier), (3, 1, 1));
        assert_eq!(rep.loops.len(), 5);
        assert_eq!(
            (rep.true_loops, rep.false_loops, rep.false_accepted),
            (1, 1, 0)
        );
        assert_eq!((rep.unmatched, rep.unmeasured), (2, 1));
        let loose = LoopThresholds {
            t_max_diff: 0.05,
            ..LoopThresholds::default()
        };
        let rep = judge_loops(&gt, &st, &loops, &loose);
        // Keyframe 5 now matches GT pose 5, from which the loop was measured: true.
        assert_eq!(rep.loops[2].verdict, Verdict::True);
        assert_eq!(rep.unmatched, 1);
    }

    #[test]
    fn parses_both_pose_shapes_and_server_bodies() {
        let flat: ServerSim3 = serde_json::from_str(
            r#"{"pose":{"tx":1,"ty":2,"tz":3,"qx":0,"qy":0,"qz":0,"qw":1},"scale":0.9}"#,
        )
        .unwrap();
        let arrays: ServerSim3 = serde_json::from_str(
            r#"{"pose":{"translation":[1,2,3],"rotation_xyzw":[0,0,0,1]},"scale":0.9}"#,
        )
        .unwrap();
        assert_eq!(flat, arrays);
        let loops: ServerLoops = serde_json::from_str(
            r#"{"session_id":"a","loops":[{"id":7,"session_id":"a","query_keyframe_id":9,
            "match_session_id":"b","match_keyframe_id":2,"match_from_query":null,"inliers":3,
            "similarity":0.5,"status":"rejected","reason":"few inliers"}]}"#,
        )
        .unwrap();
        assert_eq!(loops.loops[0].match_keyframe_id, 2);
        assert!(loops.loops[0].match_from_query.is_none());
        let t: ServerTrajectory = serde_json::from_str(
            r#"{"session_id":"a","revision":2,"poses":[{"keyframe_id":4,"timestamp":1.5,
            "world_from_camera":{"tx":0,"ty":0,"tz":0,"qx":0,"qy":0,"qz":0,"qw":1},"scale":1}]}"#,
        )
        .unwrap();
        let mut st = KeyframeStamps::new();
        t.add_stamps(&mut st);
        assert_eq!(st[&("a".to_string(), 4)], 1.5);
        // The JSON names of the verdicts are the table's.
        for v in [
            Verdict::True,
            Verdict::False,
            Verdict::Unmatched,
            Verdict::Unmeasured,
        ] {
            assert_eq!(serde_json::to_value(v).unwrap(), v.as_str());
        }
    }
}
