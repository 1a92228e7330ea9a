//! Lifting a keyframe's keypoints to 3-D in its own camera frame (step 1 of verification):
//! from the client's dense depth image, from its sparse depths, or by triangulation with the
//! neighbouring keyframes along the odometry (see the [module docs](super)).

use loopd_features::FeatureSet;
use loopd_geometry::triangulate::{TriangulationParams, triangulate_hosted};
use loopd_geometry::{Distortion, Pinhole, SE3, upper_median};
use nalgebra::{Vector2, Vector3};

use super::matcher::PairMatcher;
use crate::config::VerifyParams;
use crate::error::Result;

/// Depth the client sent with a keyframe, for lifting its keypoints.
#[derive(Debug, Clone)]
pub enum HostDepth {
    /// Nothing: triangulate from the neighbours.
    None,
    /// Sparse inverse depths; only their median is used (initial inverse depth).
    SparseMedianInverse(f64),
    /// Sparse inverse depths' median: it seeds the triangulation, and the triangulated points
    /// are then scaled to have its depth as their median ([`SparseDepthUse::Scale`]).
    SparseScale(f64),
    /// Sparse inverse depths `(u, v, 1/z)` used directly: a keypoint takes the depth of the
    /// nearest point within `radius_px` (for a single image, which has no neighbours).
    SparsePoints {
        /// The points.
        points: Vec<[f64; 3]>,
        /// Search radius, pixels.
        radius_px: f64,
    },
    /// A dense depth map in the session's units: `depth[v * width + u]`, 0 = no data, registered
    /// to the *distorted* image (keypoints are undistorted; they are distorted back with
    /// `distortion` to look their depth up).
    Dense {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Depth per pixel.
        depth: Vec<f32>,
        /// OpenCV distortion of the camera.
        distortion: Distortion,
    },
}

/// One keyframe with its neighbours, ready to be lifted.
pub struct Triplet<'a> {
    /// The keyframe.
    pub host: &'a FeatureSet,
    /// Its pose, world_from_camera (the latest odometry).
    pub world_from_host: SE3,
    /// Neighbour keyframes with their poses.
    pub neighbours: Vec<(&'a FeatureSet, SE3)>,
    /// Client depth.
    pub depth: HostDepth,
    /// Intrinsics.
    pub camera: Pinhole,
}

/// Keypoints of a host keyframe with a 3-D point in its camera frame.
#[derive(Debug, Clone, Default)]
pub struct LiftedPoints {
    /// Keypoint indices into the host's feature set.
    pub keypoints: Vec<u32>,
    /// Camera-frame points, same order.
    pub points: Vec<Vector3<f64>>,
    /// Keypoints that had enough observations to be tried.
    pub tried: usize,
    /// The neighbour observations each triangulated point was lifted from,
    /// `(neighbour_from_host, keypoint px)`, same order as `points`; kept only for
    /// `VerifyParams::joint_ba`, empty otherwise and when the points came from the client's
    /// depth.
    pub observations: Vec<Vec<(SE3, Vector2<f64>)>>,
}

/// Lifts a host keyframe's keypoints to camera-frame 3-D points.
pub fn lift(t: &Triplet<'_>, matcher: &dyn PairMatcher, p: &VerifyParams) -> Result<LiftedPoints> {
    let out = match &t.depth {
        HostDepth::Dense {
            width,
            height,
            depth,
            distortion,
        } => lift_dense(t, (*width, *height), depth, distortion),
        HostDepth::SparsePoints { points, radius_px } => lift_sparse(t, points, *radius_px),
        HostDepth::None | HostDepth::SparseMedianInverse(_) | HostDepth::SparseScale(_) => {
            let out = far_filter(triangulate(t, matcher, p)?, p.far_ratio);
            return Ok(match t.depth {
                HostDepth::SparseScale(d) => scale_to_median_inverse_depth(out, d),
                _ => out,
            });
        }
    };
    Ok(far_filter(out, p.far_ratio))
}

/// Keypoints lifted with a dense depth image registered to the distorted image.
fn lift_dense(
    t: &Triplet<'_>,
    (width, height): (usize, usize),
    depth: &[f32],
    distortion: &Distortion,
) -> LiftedPoints {
    let mut out = LiftedPoints::default();
    let c = &t.camera;
    for (k, kp) in t.host.keypoints.iter().enumerate() {
        let (ud, vd) = distort_pixel(c, distortion, kp[0] as f64, kp[1] as f64);
        let (u, v) = (ud.round() as isize, vd.round() as isize);
        if u < 0 || v < 0 || u as usize >= width || v as usize >= height {
            continue;
        }
        let z = depth[v as usize * width + u as usize] as f64;
        out.tried += 1;
        if z > 0.0 && z.is_finite() {
            let uv = Vector2::new(kp[0] as f64, kp[1] as f64);
            out.keypoints.push(k as u32);
            out.points.push(c.unproject(&uv, 1.0 / z));
        }
    }
    out
}

/// Keypoints lifted with the nearest sparse point `(u, v, 1/z)` within `radius_px`.
fn lift_sparse(t: &Triplet<'_>, points: &[[f64; 3]], radius_px: f64) -> LiftedPoints {
    let mut out = LiftedPoints::default();
    for (k, kp) in t.host.keypoints.iter().enumerate() {
        let (u, v) = (kp[0] as f64, kp[1] as f64);
        let best = points
            .iter()
            .map(|q| ((q[0] - u).powi(2) + (q[1] - v).powi(2), q[2]))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        out.tried += 1;
        if let Some((d2, inv)) = best
            && d2 <= radius_px * radius_px
            && inv > 0.0
        {
            out.keypoints.push(k as u32);
            out.points
                .push(t.camera.unproject(&Vector2::new(u, v), inv));
        }
    }
    out
}

/// Keypoints triangulated from their LightGlue matches in the neighbours, the odometry poses
/// fixed; sparse client depth (its median) is the initial inverse depth.
fn triangulate(
    t: &Triplet<'_>,
    matcher: &dyn PairMatcher,
    p: &VerifyParams,
) -> Result<LiftedPoints> {
    let host = t.host;
    let mut out = LiftedPoints::default();
    let mut obs: Vec<Vec<(SE3, Vector2<f64>)>> = vec![Vec::new(); host.len()];
    for (nb, pose) in &t.neighbours {
        for [a, b] in matcher.pairs((*nb).into(), host.into())? {
            let kp = nb.keypoints[a as usize];
            obs[b as usize].push((*pose, Vector2::new(kp[0] as f64, kp[1] as f64)));
        }
    }
    let init = match t.depth {
        HostDepth::SparseMedianInverse(d) | HostDepth::SparseScale(d) if d > 0.0 => Some(d),
        _ => None,
    };
    let tp = TriangulationParams {
        max_reprojection_px: p.max_reprojection_px,
        min_depth: 1e-9,
        max_depth: f64::INFINITY,
        min_parallax_deg: p.min_parallax_deg,
        ..TriangulationParams::default()
    };
    for (k, o) in obs.iter().enumerate() {
        if o.len() < p.min_observations.max(1) {
            continue;
        }
        out.tried += 1;
        let kp = host.keypoints[k];
        let uv = Vector2::new(kp[0] as f64, kp[1] as f64);
        if let Ok(pt) = triangulate_hosted(&t.camera, &t.world_from_host, &uv, o, init, &tp) {
            out.keypoints.push(k as u32);
            out.points.push(pt.p_host);
            if p.joint_ba {
                out.observations.push(
                    o.iter()
                        .map(|(world_from_nb, uv)| {
                            (world_from_nb.inverse().compose(&t.world_from_host), *uv)
                        })
                        .collect(),
                );
            }
        }
    }
    Ok(out)
}

/// Scales the points about the camera centre so that their median depth is `1 / d` (the
/// client's sparse median inverse depth `d`; unchanged when `d ≤ 0` or there are no points).
fn scale_to_median_inverse_depth(mut out: LiftedPoints, d: f64) -> LiftedPoints {
    if d > 0.0
        && let Some(m) = upper_median(out.points.iter().map(|p| p.z).collect())
    {
        let k = 1.0 / (d * m);
        for q in &mut out.points {
            *q *= k;
        }
    }
    out
}

fn far_filter(mut l: LiftedPoints, far_ratio: f64) -> LiftedPoints {
    let Some(m) = upper_median(l.points.iter().map(|p| p.z).collect()) else {
        return l;
    };
    let keep: Vec<bool> = l
        .points
        .iter()
        .map(|p| p.z > 0.0 && p.z < far_ratio * m)
        .collect();
    retain_flagged(&mut l.keypoints, &keep);
    retain_flagged(&mut l.points, &keep);
    if !l.observations.is_empty() {
        retain_flagged(&mut l.observations, &keep);
    }
    l
}

/// Keeps the elements of `v` whose flag in `keep` (same length) is set.
fn retain_flagged<T>(v: &mut Vec<T>, keep: &[bool]) {
    let mut flags = keep.iter();
    v.retain(|_| *flags.next().expect("one flag per element"));
}

/// The image pixel of an ideal pixel `(u, v)` of camera `c` with `distortion`.
fn distort_pixel(c: &Pinhole, distortion: &Distortion, u: f64, v: f64) -> (f64, f64) {
    if distortion.is_identity() {
        return (u, v);
    }
    let (xd, yd) = distortion.distort_normalised((u - c.cx) / c.fx, (v - c.cy) / c.fy);
    (c.fx * xd + c.cx, c.fy * yd + c.cy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use loopd_features::MatchInput;

    /// Pairs keypoint k of one set with keypoint k of the other (the synthetic sets below list
    /// the same scene points in the same order).
    struct SameIndex;
    impl PairMatcher for SameIndex {
        fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> Result<Vec<[u32; 2]>> {
            let n = a.keypoints.len().min(b.keypoints.len()) as u32;
            Ok((0..n).map(|k| [k, k]).collect())
        }
    }

    fn feature_set(keypoints: Vec<[f32; 2]>) -> FeatureSet {
        let n = keypoints.len();
        FeatureSet {
            model: loopd_features::ModelId {
                name: "synthetic".into(),
                weights_sha256: String::new(),
                config: loopd_features::DiskConfig::default(),
            },
            image_width: 640,
            image_height: 480,
            scores: vec![1.0; n],
            descriptors: vec![0.0; n * 128],
            keypoints,
        }
    }

    /// A host camera at the origin and neighbours 0.1 to its left and right (world = host
    /// frame), looking at points 2–4 units deep; keypoints are their exact projections.
    struct Scene {
        truth: Vec<Vector3<f64>>,
        host: FeatureSet,
        neighbours: Vec<(FeatureSet, SE3)>,
        camera: Pinhole,
    }

    fn scene() -> Scene {
        let camera = Pinhole {
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3,
        };
        let points: Vec<Vector3<f64>> = (0..40)
            .map(|k| {
                let (a, b) = ((k % 8) as f64, (k / 8) as f64);
                Vector3::new(-0.8 + 0.2 * a, -0.5 + 0.25 * b, 2.0 + 0.05 * k as f64)
            })
            .collect();
        let project = |from_world: &SE3| -> FeatureSet {
            feature_set(
                points
                    .iter()
                    .map(|p| {
                        let uv = camera.project(&from_world.act(p)).unwrap();
                        [uv.x as f32, uv.y as f32]
                    })
                    .collect(),
            )
        };
        let host = project(&SE3::identity());
        let neighbours = [-0.1, 0.1]
            .into_iter()
            .map(|x| {
                let world_from_nb = SE3::from_parts(
                    nalgebra::UnitQuaternion::identity(),
                    Vector3::new(x, 0.0, 0.0),
                );
                (project(&world_from_nb.inverse()), world_from_nb)
            })
            .collect();
        Scene {
            truth: points,
            host,
            neighbours,
            camera,
        }
    }

    fn lift_with(depth: HostDepth, p: &VerifyParams) -> (Vec<Vector3<f64>>, LiftedPoints) {
        let Scene {
            truth,
            host,
            neighbours,
            camera,
        } = scene();
        let t = Triplet {
            host: &host,
            world_from_host: SE3::identity(),
            neighbours: neighbours.iter().map(|(f, pose)| (f, *pose)).collect(),
            depth,
            camera,
        };
        (truth, lift(&t, &SameIndex, p).unwrap())
    }

    #[test]
    fn sparse_depth_seeds_scales_or_replaces_the_triangulation() {
        let p = VerifyParams::default();
        // Seed: the neighbours decide the depth, whatever the seed says.
        let (truth, seeded) = lift_with(HostDepth::SparseMedianInverse(1.0 / 7.0), &p);
        assert_eq!(seeded.points.len(), truth.len());
        for (k, q) in seeded.keypoints.iter().zip(&seeded.points) {
            // Keypoints are f32 pixels: ~1e-5 px of rounding, times depth over baseline.
            assert!(
                (q - truth[*k as usize]).norm() < 1e-4,
                "{q} vs {}",
                truth[*k as usize]
            );
        }
        // Scale: the same cloud, scaled about the camera centre to the sparse median depth.
        let true_median = upper_median(truth.iter().map(|p| p.z).collect()).unwrap();
        let (_, scaled) = lift_with(HostDepth::SparseScale(1.0 / (2.5 * true_median)), &p);
        assert_eq!(scaled.keypoints, seeded.keypoints);
        for (k, q) in scaled.keypoints.iter().zip(&scaled.points) {
            assert!((q - 2.5 * truth[*k as usize]).norm() < 2.5e-4);
        }
        // Points: keypoints within the radius of a sparse point take its depth; no others.
        let Scene { host, camera, .. } = scene();
        let sparse: Vec<[f64; 3]> = [3usize, 17, 30]
            .iter()
            .map(|&k| {
                let kp = host.keypoints[k];
                [kp[0] as f64 + 2.0, kp[1] as f64 - 1.0, 0.25]
            })
            .collect();
        let depth = HostDepth::SparsePoints {
            points: sparse,
            radius_px: 3.0,
        };
        let (_, direct) = lift_with(depth, &p);
        assert_eq!(direct.keypoints, vec![3, 17, 30]);
        for (k, q) in direct.keypoints.iter().zip(&direct.points) {
            let kp = host.keypoints[*k as usize];
            let uv = camera.project(q).unwrap();
            assert!((q.z - 4.0).abs() < 1e-9);
            assert!((uv.x - kp[0] as f64).abs() < 1e-4 && (uv.y - kp[1] as f64).abs() < 1e-4);
        }
        assert!(direct.observations.is_empty());
    }
}
