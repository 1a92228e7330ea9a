//! Joint refinement of a loop's Sim(3) and its points' depths over both keyframes'
//! neighbourhoods: a small bundle adjustment with the odometry poses inside each neighbourhood
//! held fixed.
//!
//! **Why.** [`crate::refine_sim3`] refines the loop by reprojection but keeps the 3-D points it
//! was given, each triangulated from one keyframe's neighbours alone. With a mostly rotating
//! camera those baselines are a few centimetres, the depths are wrong by tens of per cent, and a
//! lateral translation of the loop is then indistinguishable from a small rotation (at 2 m,
//! 1.5° moves the image as much as 5 cm). On TUM fr1_rpy the refined loops had the right
//! rotation to 1–2° but a translation near zero where the cameras were 3–7 cm apart. Here every
//! matched point is one unknown depth seen by all the cameras that observed it: the query
//! keyframe, its neighbours, the match keyframe and the match's neighbours. The depths and the
//! loop are estimated together, so the loop's own baseline contributes parallax too.
//!
//! **Problem.** Source = the query keyframe `i` (it hosts the points), target = the match `j`,
//! `S = j_from_i = (s, R, t)`. Track `k` has the source keypoint `u_k` and inverse depth `ρ_k`,
//! so `X_k = K⁻¹ũ_k / ρ_k` in camera `i`. Its observations are
//! - in source neighbour `n` (`n_from_i`, odometry, SE(3)): `π(T_n·X_k) − u_{k,n}`,
//! - in the target: `π(S·X_k) − u_{k,j}`,
//! - in target neighbour `m` (`m_from_j`, odometry): `π(T_m·S·X_k) − u_{k,m}`,
//!
//! `min_{S, ρ} Σ ρ_H(‖r‖) + (Δσ / σ_prior)²` with `ρ_H` Huber per observation (pixels) and a
//! prior on the change of log-scale `Δσ` from the initial model (weak by default: the target
//! neighbourhood's baseline observes the scale).
//!
//! **Solver.** Levenberg–Marquardt on the left perturbation `S ← exp(δ)·S`, `δ = [ρ, ω, σ]`,
//! and `ρ_k ← ρ_k + Δρ_k`, with the depths eliminated by the Schur complement (one scalar
//! each). Jacobians: `∂(exp(δ)·Z)/∂δ = [I, −[Z]ₓ, Z]`, `∂X/∂ρ = −X/ρ`. Rounds alternate
//! optimisation on the active observations with a recount over all of them: an observation is
//! active if it reprojects within `inlier_px`; a track is an inlier when every one of its
//! observations is active and its point lies in front of every camera.
//!
//! **Information.** The Schur complement of the Sim(3) block at the solution, for a pixel σ of
//! 1, is the information of `δ` (left perturbation of `S`). [`LoopBa::information_right`]
//! converts it to the right perturbation `S·exp(ε)` (`ε = Ad(S⁻¹)·δ`) that the pose graph's
//! residual `Log(z⁻¹·T_i⁻¹·T_j)` uses.

use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};

use crate::error::GeometryError;
use crate::pose_graph::RobustKernel;
use crate::se3::SE3;
use crate::sim3::{Matrix7, Sim3, Vector7};
use crate::sim3_refine::{check_inputs, point_jacobian};
use crate::triangulate::Pinhole;

/// One matched point: the source keypoint that hosts it, its initial inverse depth and its
/// observations in the other cameras (undistorted pixels).
#[derive(Clone, Debug, PartialEq)]
pub struct LoopTrack {
    /// Keypoint in the source (query) image, px.
    pub uv_source: Vector2<f64>,
    /// Initial inverse depth along the source ray, 1 / source units, > 0.
    pub inv_depth: f64,
    /// `(neighbour_from_source, keypoint)` in source neighbours (odometry poses, source units).
    pub source_neighbours: Vec<(SE3, Vector2<f64>)>,
    /// Keypoint in the target (match) image, px.
    pub uv_target: Vector2<f64>,
    /// `(neighbour_from_target, keypoint)` in target neighbours (odometry poses, target units).
    pub target_neighbours: Vec<(SE3, Vector2<f64>)>,
}

/// Settings of [`refine_loop_ba`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopBaParams {
    /// Huber threshold on each observation's pixel error.
    pub huber_px: f64,
    /// An observation is active when its pixel error is below this.
    pub inlier_px: f64,
    /// Standard deviation of the log-scale change allowed from the initial model.
    pub scale_prior: f64,
    /// Optimise / recount rounds.
    pub rounds: usize,
    /// Levenberg–Marquardt iterations per round.
    pub iterations: usize,
}

impl Default for LoopBaParams {
    fn default() -> Self {
        Self {
            huber_px: 2.0,
            inlier_px: 4.0,
            scale_prior: 1.0,
            rounds: 3,
            iterations: 20,
        }
    }
}

/// Result of [`refine_loop_ba`].
#[derive(Clone, Debug, PartialEq)]
pub struct LoopBa {
    /// The refined `target_from_source`.
    pub model: Sim3,
    /// Refined inverse depths, one per track (source units⁻¹).
    pub inv_depths: Vec<f64>,
    /// Inlier flag per track.
    pub inliers: Vec<bool>,
    /// Number of inlier tracks.
    pub num_inliers: usize,
    /// RMS pixel error over the inlier tracks' observations.
    pub rms_px: f64,
    /// Information (7×7, pixel σ = 1) of the left perturbation `δ` of `model`, depths
    /// marginalised, inlier tracks only, without the scale prior.
    pub information_left: Matrix7,
}

impl LoopBa {
    /// The information of the right perturbation `ε` (`model·exp(ε)`), for a pixel noise
    /// `sigma_px`: with `δ = Ad(S)·ε`, `Ω_ε = Ad(S)ᵀ·Ω_δ·Ad(S) / σ²`.
    pub fn information_right(&self, sigma_px: f64) -> Matrix7 {
        let ad = self.model.adjoint();
        ad.transpose() * self.information_left * ad / (sigma_px * sigma_px)
    }
}

/// Which camera of a track an observation is in.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Cam<'a> {
    Source(&'a SE3),
    Target,
    TargetNeighbour(&'a SE3),
}

/// A track's observations, in a fixed order: source neighbours, target, target neighbours.
fn observations(t: &LoopTrack) -> impl Iterator<Item = (Cam<'_>, &Vector2<f64>)> {
    t.source_neighbours
        .iter()
        .map(|(p, uv)| (Cam::Source(p), uv))
        .chain(std::iter::once((Cam::Target, &t.uv_target)))
        .chain(
            t.target_neighbours
                .iter()
                .map(|(p, uv)| (Cam::TargetNeighbour(p), uv)),
        )
}

/// Residual of one observation and its Jacobians (2×7 on `δ`, 2×1 on `ρ`); `None` behind the
/// camera.
#[allow(clippy::type_complexity)]
fn linearise(
    s: &Sim3,
    x: &Vector3<f64>,
    rho: f64,
    cam: Cam<'_>,
    uv: &Vector2<f64>,
    c: (&Pinhole, &Pinhole),
) -> Option<(Vector2<f64>, SMatrix<f64, 2, 7>, Vector2<f64>)> {
    let dx = -x / rho;
    match cam {
        Cam::Source(p) => {
            let y = p.act(x);
            let jp = c.0.project_jacobian(&y);
            let r = c.0.project(&y)? - uv;
            Some((r, SMatrix::zeros(), jp * (p.rotation_matrix() * dx)))
        }
        Cam::Target => {
            let z = s.act(x);
            let jp = c.1.project_jacobian(&z);
            let r = c.1.project(&z)? - uv;
            let sr: Matrix3<f64> = s.rotation_matrix() * s.scale;
            Some((r, jp * point_jacobian(&z), jp * (sr * dx)))
        }
        Cam::TargetNeighbour(p) => {
            let z = s.act(x);
            let w = p.act(&z);
            let jp = c.1.project_jacobian(&w);
            let r = c.1.project(&w)? - uv;
            let rm = p.rotation_matrix();
            let sr: Matrix3<f64> = s.rotation_matrix() * s.scale;
            Some((r, jp * rm * point_jacobian(&z), jp * (rm * sr * dx)))
        }
    }
}

fn residual(
    s: &Sim3,
    x: &Vector3<f64>,
    cam: Cam<'_>,
    uv: &Vector2<f64>,
    c: (&Pinhole, &Pinhole),
) -> Option<Vector2<f64>> {
    match cam {
        Cam::Source(p) => Some(c.0.project(&p.act(x))? - uv),
        Cam::Target => Some(c.1.project(&s.act(x))? - uv),
        Cam::TargetNeighbour(p) => Some(c.1.project(&p.act(&s.act(x)))? - uv),
    }
}

struct Problem<'a> {
    tracks: &'a [LoopTrack],
    cams: (&'a Pinhole, &'a Pinhole),
    huber: RobustKernel,
    p: &'a LoopBaParams,
    sigma0: f64,
}

impl Problem<'_> {
    fn point(&self, k: usize, rho: f64) -> Vector3<f64> {
        self.cams.0.unproject(&self.tracks[k].uv_source, rho)
    }

    /// Robust cost of the active observations; an observation behind its camera (or a
    /// non-positive depth) costs as a Huber error of 100 × the threshold.
    fn cost(&self, s: &Sim3, rhos: &[f64], active: &[Vec<bool>]) -> f64 {
        let behind = 0.5 * self.huber.rho((100.0 * self.p.huber_px).powi(2));
        let mut c = 0.0;
        for (k, t) in self.tracks.iter().enumerate() {
            let x = self.point(k, rhos[k]);
            for ((cam, uv), _) in observations(t).zip(&active[k]).filter(|(_, a)| **a) {
                c += match residual(s, &x, cam, uv, self.cams) {
                    Some(r) if rhos[k] > 0.0 => 0.5 * self.huber.rho(r.norm_squared()),
                    _ => behind,
                };
            }
        }
        let ds = (s.scale.ln() - self.sigma0) / self.p.scale_prior;
        c + 0.5 * ds * ds
    }

    /// Normal equations with the depths eliminated: the reduced `(A, b)` on `δ`, and per track
    /// `(H_δρ, H_ρρ, g_ρ)` for the back-substitution.
    #[allow(clippy::type_complexity)]
    fn normal_equations(
        &self,
        s: &Sim3,
        rhos: &[f64],
        active: &[Vec<bool>],
    ) -> (Matrix7, Vector7, Vec<(Vector7, f64, f64)>) {
        let mut h = Matrix7::zeros();
        let mut g = Vector7::zeros();
        let mut per = Vec::with_capacity(self.tracks.len());
        for (k, t) in self.tracks.iter().enumerate() {
            let x = self.point(k, rhos[k]);
            let (mut hsr, mut hrr, mut gr) = (Vector7::zeros(), 0.0, 0.0);
            for ((cam, uv), _) in observations(t).zip(&active[k]).filter(|(_, a)| **a) {
                let Some((r, js, jr)) = linearise(s, &x, rhos[k], cam, uv, self.cams) else {
                    continue;
                };
                let w = self.huber.weight(r.norm_squared());
                h += js.transpose() * js * w;
                g += js.transpose() * r * w;
                hsr += js.transpose() * jr * w;
                hrr += jr.norm_squared() * w;
                gr += jr.dot(&r) * w;
            }
            per.push((hsr, hrr, gr));
        }
        (h, g, per)
    }

    fn optimise(&self, mut s: Sim3, mut rhos: Vec<f64>, active: &[Vec<bool>]) -> (Sim3, Vec<f64>) {
        let mut cost = self.cost(&s, &rhos, active);
        let mut lambda = 1e-3;
        for _ in 0..self.p.iterations {
            let (h, g, per) = self.normal_equations(&s, &rhos, active);
            let ip = 1.0 / self.p.scale_prior;
            let mut improved = false;
            for _ in 0..10 {
                let mut a = h;
                let mut b = g;
                a[(6, 6)] += ip * ip;
                b[6] += ip * ip * (s.scale.ln() - self.sigma0);
                for k in 0..7 {
                    a[(k, k)] += lambda * (h[(k, k)] + 1e-9);
                }
                let damped: Vec<f64> = per
                    .iter()
                    .map(|(_, hrr, _)| hrr * (1.0 + lambda) + 1e-12)
                    .collect();
                for ((hsr, _, gr), d) in per.iter().zip(&damped) {
                    a -= hsr * hsr.transpose() / *d;
                    b -= hsr * (*gr / *d);
                }
                let Some(step) = a.cholesky().map(|c| c.solve(&(-b))) else {
                    lambda *= 10.0;
                    continue;
                };
                let cand_rhos: Vec<f64> = per
                    .iter()
                    .zip(&damped)
                    .zip(&rhos)
                    .map(|(((hsr, _, gr), d), r)| r - (gr + hsr.dot(&step)) / d)
                    .collect();
                let cand = Sim3::exp(&step).compose(&s);
                let c = self.cost(&cand, &cand_rhos, active);
                if c < cost {
                    improved = (cost - c) > 1e-10 * cost.max(1e-300);
                    (s, rhos, cost) = (cand, cand_rhos, c);
                    lambda = (lambda * 0.3).max(1e-9);
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        (s, rhos)
    }

    /// Active observations under `(s, ρ)`, inlier tracks, and the RMS error over their
    /// observations.
    fn recount(&self, s: &Sim3, rhos: &[f64]) -> (Vec<Vec<bool>>, Vec<bool>, usize, f64) {
        let (mut n, mut sq, mut m) = (0usize, 0.0, 0usize);
        let mut active = Vec::with_capacity(self.tracks.len());
        let mut inliers = Vec::with_capacity(self.tracks.len());
        for (k, t) in self.tracks.iter().enumerate() {
            let x = self.point(k, rhos[k]);
            let res: Vec<Option<Vector2<f64>>> = observations(t)
                .map(|(cam, uv)| residual(s, &x, cam, uv, self.cams).filter(|_| rhos[k] > 0.0))
                .collect();
            let act: Vec<bool> = res
                .iter()
                .map(|r| r.is_some_and(|r| r.norm() < self.p.inlier_px))
                .collect();
            let inlier = act.iter().all(|a| *a);
            if inlier {
                n += 1;
                for r in res.iter().flatten() {
                    sq += r.norm_squared();
                    m += 1;
                }
            }
            inliers.push(inlier);
            active.push(act);
        }
        let rms = if m > 0 {
            (sq / m as f64).sqrt()
        } else {
            f64::NAN
        };
        (active, inliers, n, rms)
    }
}

/// Refines `initial` (`target_from_source`) and the tracks' depths (see the module docs).
/// `initial_inliers` selects the tracks of the first round (with all their observations).
///
/// # Errors
/// Mismatched lengths, invalid parameters or a non-positive or non-finite initial depth.
pub fn refine_loop_ba(
    tracks: &[LoopTrack],
    source_camera: &Pinhole,
    target_camera: &Pinhole,
    initial: &Sim3,
    initial_inliers: &[bool],
    params: &LoopBaParams,
) -> Result<LoopBa, GeometryError> {
    check_inputs(
        tracks.len(),
        initial_inliers.len(),
        [params.huber_px, params.inlier_px, params.scale_prior],
    )?;
    if let Some(t) = tracks
        .iter()
        .find(|t| !(t.inv_depth > 0.0 && t.inv_depth.is_finite()))
    {
        return Err(GeometryError::InvalidParameter {
            name: "inv_depth",
            reason: format!("{} must be finite and > 0", t.inv_depth),
        });
    }
    let problem = Problem {
        tracks,
        cams: (source_camera, target_camera),
        huber: RobustKernel::Huber {
            scale: params.huber_px,
        },
        p: params,
        sigma0: initial.scale.ln(),
    };
    let mut model = *initial;
    let mut rhos: Vec<f64> = tracks.iter().map(|t| t.inv_depth).collect();
    let mut active: Vec<Vec<bool>> = tracks
        .iter()
        .zip(initial_inliers)
        .map(|(t, &on)| vec![on; observations(t).count()])
        .collect();
    let (mut act, mut inliers, mut count, mut rms) = problem.recount(&model, &rhos);
    for _ in 0..params.rounds.max(1) {
        if active.iter().filter(|a| a.iter().any(|x| *x)).count() < 3 {
            break;
        }
        (model, rhos) = problem.optimise(model, rhos, &active);
        (act, inliers, count, rms) = problem.recount(&model, &rhos);
        if act == active {
            break;
        }
        active.clone_from(&act);
    }
    let only_inliers: Vec<Vec<bool>> = act
        .iter()
        .zip(&inliers)
        .map(|(a, &i)| a.iter().map(|x| *x && i).collect())
        .collect();
    let (h, _, per) = problem.normal_equations(&model, &rhos, &only_inliers);
    let mut info = h;
    for (hsr, hrr, _) in &per {
        if *hrr > 0.0 {
            info -= hsr * hsr.transpose() / *hrr;
        }
    }
    Ok(LoopBa {
        model,
        inv_depths: rhos,
        inliers,
        num_inliers: count,
        rms_px: rms,
        information_left: 0.5 * (info + info.transpose()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim3_refine::{PairObservation, RefineParams, refine_sim3};
    use nalgebra::UnitQuaternion;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A loop between two keyframes 4 cm apart (units: metres), rotated by ~4°, at unit scale.
    fn truth() -> Sim3 {
        Sim3::from_parts(
            UnitQuaternion::from_euler_angles(0.03, -0.05, 0.02),
            Vector3::new(0.03, -0.02, 0.015),
            1.0,
        )
    }

    /// Neighbours 2 cm to either side with a little rotation, as a rotating hand-held camera.
    fn neighbours() -> Vec<SE3> {
        vec![
            SE3::from_parts(
                UnitQuaternion::from_euler_angles(0.01, 0.03, 0.0),
                Vector3::new(0.02, 0.0, 0.005),
            ),
            SE3::from_parts(
                UnitQuaternion::from_euler_angles(-0.01, -0.03, 0.01),
                Vector3::new(-0.015, 0.01, 0.0),
            ),
        ]
    }

    /// Tracks with pixel noise `px` on every observation; initial inverse depths wrong by a
    /// factor in `[1 − depth_noise, 1 + depth_noise]`.
    fn scene(n: usize, px: f64, depth_noise: f64, seed: u64) -> (Vec<LoopTrack>, Vec<f64>) {
        let (c, s, nb) = (Pinhole::tum_fr1(), truth(), neighbours());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = |rng: &mut ChaCha8Rng| {
            Vector2::new(rng.random_range(-px..=px), rng.random_range(-px..=px))
        };
        let inside =
            |uv: &Vector2<f64>| (0.0..640.0).contains(&uv.x) && (0.0..480.0).contains(&uv.y);
        let (mut tracks, mut true_rho) = (Vec::new(), Vec::new());
        while tracks.len() < n {
            let uv = Vector2::new(rng.random_range(40.0..600.0), rng.random_range(40.0..440.0));
            let z = rng.random_range(0.8..3.0);
            let x = c.unproject(&uv, 1.0 / z);
            let (Some(uj), Some(a), Some(b), Some(ma), Some(mb)) = (
                c.project(&s.act(&x)),
                c.project(&nb[0].act(&x)),
                c.project(&nb[1].act(&x)),
                c.project(&nb[0].act(&s.act(&x))),
                c.project(&nb[1].act(&s.act(&x))),
            ) else {
                continue;
            };
            if ![uj, a, b, ma, mb].iter().all(inside) {
                continue;
            }
            let f = 1.0 + rng.random_range(-depth_noise..=depth_noise);
            tracks.push(LoopTrack {
                uv_source: uv,
                inv_depth: f / z,
                source_neighbours: vec![(nb[0], a + noise(&mut rng)), (nb[1], b + noise(&mut rng))],
                uv_target: uj + noise(&mut rng),
                target_neighbours: vec![
                    (nb[0], ma + noise(&mut rng)),
                    (nb[1], mb + noise(&mut rng)),
                ],
            });
            true_rho.push(1.0 / z);
        }
        (tracks, true_rho)
    }

    /// The analytic Jacobians of every observation kind against central differences.
    #[test]
    fn jacobians_match_finite_differences() {
        let (c, s) = (Pinhole::tum_fr1(), truth());
        let (tracks, _) = scene(1, 0.0, 0.2, 3);
        let t = &tracks[0];
        let rho = t.inv_depth;
        let x = c.unproject(&t.uv_source, rho);
        let h = 1e-6;
        for (cam, uv) in observations(t) {
            let (_, js, jr) = linearise(&s, &x, rho, cam, uv, (&c, &c)).unwrap();
            for k in 0..7 {
                let mut d = Vector7::zeros();
                d[k] = h;
                let rp = residual(&Sim3::exp(&d).compose(&s), &x, cam, uv, (&c, &c)).unwrap();
                let rm = residual(&Sim3::exp(&(-d)).compose(&s), &x, cam, uv, (&c, &c)).unwrap();
                let num = (rp - rm) / (2.0 * h);
                for r in 0..2 {
                    assert!(
                        (num[r] - js[(r, k)]).abs() < 1e-4 * (1.0 + js[(r, k)].abs()),
                        "{cam:?} d/dδ{k} row {r}: {} vs {}",
                        num[r],
                        js[(r, k)]
                    );
                }
            }
            let xp = c.unproject(&t.uv_source, rho + h);
            let xm = c.unproject(&t.uv_source, rho - h);
            let num = (residual(&s, &xp, cam, uv, (&c, &c)).unwrap()
                - residual(&s, &xm, cam, uv, (&c, &c)).unwrap())
                / (2.0 * h);
            for r in 0..2 {
                assert!(
                    (num[r] - jr[r]).abs() < 1e-4 * (1.0 + jr[r].abs()),
                    "{cam:?} d/dρ row {r}: {} vs {}",
                    num[r],
                    jr[r]
                );
            }
        }
    }

    /// The failure this module exists for: depths wrong by ±40 % (small-baseline
    /// triangulation). The reprojection refinement with those depths fixed keeps a translation
    /// error of centimetres; estimating depths and loop together recovers the translation to
    /// millimetres and the depths to a few per cent, at 0.5 px of pixel noise.
    #[test]
    fn joint_refinement_recovers_the_translation_that_fixed_depths_lose() {
        let (c, s) = (Pinhole::tum_fr1(), truth());
        let (tracks, true_rho) = scene(150, 0.5, 0.4, 7);
        // The fixed-depth refinement gets the same wrong source depths, and target points with
        // their own independent error (each side triangulated alone).
        let pairs: Vec<PairObservation> = tracks
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let p_source = c.unproject(&t.uv_source, t.inv_depth);
                let truth_target = s.act(&c.unproject(&t.uv_source, true_rho[k]));
                PairObservation {
                    p_source,
                    uv_source: t.uv_source,
                    p_target: truth_target * (1.0 + 0.4 * (1.7 * k as f64).sin()),
                    uv_target: t.uv_target,
                }
            })
            .collect();
        let all = vec![true; tracks.len()];
        let fixed = refine_sim3(&pairs, &c, &c, &s, &all, &RefineParams::default()).unwrap();
        let t_fixed = (fixed.model.translation - s.translation).norm();
        let ba = refine_loop_ba(
            &tracks,
            &c,
            &c,
            &fixed.model,
            &all,
            &LoopBaParams::default(),
        )
        .unwrap();
        let t_ba = (ba.model.translation - s.translation).norm();
        let r_ba = ba.model.rotation.angle_to(&s.rotation).to_degrees();
        eprintln!(
            "DBG t_fixed {t_fixed} t_ba {t_ba} r_ba {r_ba} s {}",
            ba.model.scale
        );
        assert!(
            t_fixed > 0.01,
            "the test needs a spoiled start: {t_fixed} m"
        );
        assert!(t_ba < 0.003, "translation error {t_fixed} → {t_ba} m");
        assert!(r_ba < 0.1, "rotation error {r_ba}°");
        assert!(
            (ba.model.scale - 1.0).abs() < 0.03,
            "scale {}",
            ba.model.scale
        );
        let depth_err = ba
            .inv_depths
            .iter()
            .zip(&true_rho)
            .map(|(a, b)| (a / b - 1.0).abs())
            .fold(0.0, f64::max);
        assert!(depth_err < 0.1, "worst inverse-depth error {depth_err}");
        assert!(
            ba.num_inliers * 10 >= tracks.len() * 9,
            "{} inliers",
            ba.num_inliers
        );
        assert!(ba.rms_px < 0.6, "rms {}", ba.rms_px);
    }

    /// The information's inverse predicts the spread of the estimate: over repeated noise draws
    /// the normalised squared error `εᵀΩε` averages about 7 (the χ²(7) mean).
    #[test]
    fn information_matches_the_spread_of_the_estimate() {
        let (c, s) = (Pinhole::tum_fr1(), truth());
        let px = 0.5;
        let mut sum = 0.0;
        let runs = 40;
        for seed in 0..runs {
            let (tracks, _) = scene(80, px, 0.3, 100 + seed);
            let all = vec![true; tracks.len()];
            let p = LoopBaParams {
                huber_px: 50.0,
                ..LoopBaParams::default()
            };
            let ba = refine_loop_ba(&tracks, &c, &c, &s, &all, &p).unwrap();
            // Uniform noise on [−px, px] has σ = px/√3.
            let info = ba.information_right(px / 3f64.sqrt());
            let eps = s.inverse().compose(&ba.model).log();
            sum += (eps.transpose() * info * eps)[(0, 0)];
        }
        let mean = sum / runs as f64;
        eprintln!("DBG mean {mean}");
        assert!((4.0..11.0).contains(&mean), "mean normalised error {mean}");
    }

    /// Gross mismatches in the target are not inliers and do not pull the loop.
    #[test]
    fn mismatches_are_outliers() {
        let (c, s) = (Pinhole::tum_fr1(), truth());
        let (mut tracks, _) = scene(100, 0.3, 0.3, 11);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for t in tracks.iter_mut().take(25) {
            t.uv_target = Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0));
        }
        let start = Sim3::exp(&Vector7::from_column_slice(&[
            0.005, 0.0, -0.005, 0.01, -0.01, 0.005, 0.05,
        ]))
        .compose(&s);
        let all = vec![true; tracks.len()];
        let ba = refine_loop_ba(&tracks, &c, &c, &start, &all, &LoopBaParams::default()).unwrap();
        assert!((ba.model.translation - s.translation).norm() < 0.003);
        assert!(ba.inliers[25..].iter().filter(|&&b| b).count() >= 70);
        let wrong_kept = ba.inliers[..25].iter().filter(|&&b| b).count();
        assert!(wrong_kept <= 1, "{wrong_kept} mismatches kept");
    }

    #[test]
    fn bad_input_is_refused() {
        let (c, s) = (Pinhole::tum_fr1(), truth());
        let (mut tracks, _) = scene(5, 0.0, 0.0, 1);
        let p = LoopBaParams::default();
        assert!(refine_loop_ba(&tracks, &c, &c, &s, &[true; 4], &p).is_err());
        let bad = LoopBaParams {
            inlier_px: f64::NAN,
            ..p
        };
        assert!(refine_loop_ba(&tracks, &c, &c, &s, &[true; 5], &bad).is_err());
        tracks[2].inv_depth = -1.0;
        assert!(refine_loop_ba(&tracks, &c, &c, &s, &[true; 5], &p).is_err());
    }
}
