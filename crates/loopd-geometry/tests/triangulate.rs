//! Structure-only triangulation with fixed poses, on seeded synthetic scenes with known points.

use loopd_geometry::triangulate::inverse_depth_residual;
use loopd_geometry::{
    HostedTrack, Pinhole, SE3, TriangulationParams, TriangulationReject, triangulate_hosted,
    triangulate_many,
};
use nalgebra::{Vector2, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const K: Pinhole = Pinhole {
    fx: 500.0,
    fy: 480.0,
    cx: 320.0,
    cy: 240.0,
};
const WIDTH: f64 = 640.0;
const HEIGHT: f64 = 480.0;

fn in_image(uv: &Vector2<f64>) -> bool {
    (0.0..WIDTH).contains(&uv.x) && (0.0..HEIGHT).contains(&uv.y)
}

/// Standard normal sample (Box–Muller; rand_distr is not a dependency).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn random_pose(rng: &mut ChaCha8Rng, trans: f64, rot: f64) -> SE3 {
    SE3::exp(&Vector6::from_fn(|i, _| {
        let s = if i < 3 { trans } else { rot };
        if s > 0.0 {
            rng.random_range(-s..s)
        } else {
            0.0
        }
    }))
}

/// Largest angle (deg) at the world point `x` between the rays from the host and the observers.
fn true_parallax(x: &Vector3<f64>, host: &SE3, obs: &[SE3]) -> f64 {
    let a = x - host.translation;
    obs.iter()
        .map(|o| {
            let b = x - o.translation;
            a.cross(&b).norm().atan2(a.dot(&b)).to_degrees()
        })
        .fold(0.0, f64::max)
}

/// A host keyframe with neighbours `i−1`, `i+1` and a point seen by all three inside the image,
/// with at least `min_parallax` degrees of true parallax.
struct Scene {
    host: SE3,
    obs: Vec<SE3>,
    /// The point in the host camera frame.
    p_host: Vector3<f64>,
    host_uv: Vector2<f64>,
    obs_uv: Vec<Vector2<f64>>,
    parallax: f64,
}

fn scene(rng: &mut ChaCha8Rng, min_parallax: f64) -> Scene {
    loop {
        let host = random_pose(rng, 5.0, 3.0);
        // Neighbouring keyframes: a baseline of up to 0.8 units, up to ~0.15 rad of rotation.
        let obs: Vec<SE3> = (0..2)
            .map(|_| host.compose(&random_pose(rng, 0.8, 0.15)))
            .collect();
        let p_host = Vector3::new(
            rng.random_range(-3.0..3.0),
            rng.random_range(-2.0..2.0),
            rng.random_range(1.0..8.0),
        );
        let x = host.act(&p_host);
        let Some(host_uv) = K.project(&p_host).filter(in_image) else {
            continue;
        };
        let obs_uv: Option<Vec<_>> = obs
            .iter()
            .map(|o| K.project(&o.inverse().act(&x)).filter(in_image))
            .collect();
        let Some(obs_uv) = obs_uv else { continue };
        let parallax = true_parallax(&x, &host, &obs);
        if parallax < min_parallax {
            continue;
        }
        return Scene {
            host,
            obs,
            p_host,
            host_uv,
            obs_uv,
            parallax,
        };
    }
}

impl Scene {
    fn observations(&self) -> Vec<(SE3, Vector2<f64>)> {
        self.obs
            .iter()
            .copied()
            .zip(self.obs_uv.iter().copied())
            .collect()
    }
}

/// Wide limits so that noise statistics are not biased by the reprojection gate.
fn loose() -> TriangulationParams {
    TriangulationParams {
        max_reprojection_px: 1e3,
        min_depth: 1e-6,
        max_depth: 1e6,
        iterations: 10,
        min_parallax_deg: 0.5,
    }
}

#[test]
fn pinhole_round_trip_and_cheirality() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..100 {
        let uv = Vector2::new(rng.random_range(0.0..WIDTH), rng.random_range(0.0..HEIGHT));
        let rho = rng.random_range(0.05..5.0);
        let p = K.unproject(&uv, rho);
        assert!((p.z - 1.0 / rho).abs() < 1e-12 * p.z);
        let back = K.project(&p).expect("in front");
        assert!((back - uv).norm() < 1e-9);
    }
    assert!(K.project(&Vector3::new(0.1, 0.2, 0.0)).is_none());
    assert!(K.project(&Vector3::new(0.1, 0.2, -1.0)).is_none());
}

#[test]
fn exact_recovery_without_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let params = TriangulationParams {
        min_depth: 1e-3,
        max_depth: 1e3,
        ..TriangulationParams::default()
    };
    let mut worst: f64 = 0.0;
    let mut worst_init: f64 = 0.0;
    let mut max_iters = 0;
    let mut sum_iters = 0;
    for _ in 0..500 {
        let s = scene(&mut rng, 1.5);
        let obs = s.observations();
        let p = triangulate_hosted(&K, &s.host, &s.host_uv, &obs, None, &params).expect("accept");
        let rel = (p.p_host - s.p_host).norm() / s.p_host.norm();
        worst = worst.max(rel);
        assert!(rel < 1e-9, "relative error {rel:e}");
        assert!((p.p_world - s.host.act(&s.p_host)).norm() < 1e-9 * (1.0 + p.p_world.norm()));
        assert!(p.max_reprojection_px < 1e-6);
        assert!((p.parallax_deg - s.parallax).abs() < 1e-6);
        // Levenberg–Marquardt alone from a poor initial inverse depth (×0.5 and ×2).
        let rho = 1.0 / s.p_host.z;
        for init in [0.5 * rho, 2.0 * rho] {
            let p = triangulate_hosted(&K, &s.host, &s.host_uv, &obs, Some(init), &params)
                .expect("accept from init");
            let rel = (p.p_host - s.p_host).norm() / s.p_host.norm();
            worst_init = worst_init.max(rel);
            max_iters = max_iters.max(p.iterations);
            sum_iters += p.iterations;
            assert!(rel < 1e-9, "from init {init}: relative error {rel:e}");
        }
    }
    println!(
        "noise-free: worst relative error {worst:.2e} (linear init), {worst_init:.2e} (LM from \
         0.5x/2x: mean {:.2}, max {max_iters} iterations)",
        sum_iters as f64 / 1000.0
    );
}

/// Relative depth standard deviation predicted by the sine rule for pixel noise `sigma` in the
/// observers only. In the triangle host centre H, observer centre O, point X with angles `α_h`
/// (at H), `α_o` (at O) and parallax `θ` (at X), the range along the host ray is
/// `|HX| = |HO|·sin α_o / sin θ`; turning the observer ray by `δ` (θ = π − α_h − α_o) gives
/// `δ ln|HX| = δ·sin α_h / (sin α_o · sin θ)`. Only pixel noise along the epipolar line turns the
/// ray in the epipolar plane; `δ` per pixel is measured along that line. Observers combine as
/// independent measurements (`1/σ² = Σ 1/σ_j²`).
fn sine_rule_sigma(s: &Scene, sigma: f64) -> f64 {
    let x = s.host.act(&s.p_host);
    let h = s.host.translation;
    let mut info = 0.0;
    for (o, uv) in s.obs.iter().zip(&s.obs_uv) {
        let c = o.translation;
        let angle = |a: Vector3<f64>, b: Vector3<f64>| a.cross(&b).norm().atan2(a.dot(&b));
        let alpha_h = angle(x - h, c - h);
        let alpha_o = angle(x - c, h - c);
        let theta = angle(x - h, x - c);
        // Epipolar direction in the observer image: the image of the host ray near X.
        let obs_from_world = o.inverse();
        let step = 1e-4 * (x - h).norm();
        let uv2 = K
            .project(&obs_from_world.act(&(x + (x - h).normalize() * step)))
            .expect("in front");
        let e = (uv2 - uv).normalize();
        // In-plane angle of the observer ray w.r.t. the baseline, as a function of the pixel.
        let ray_angle = |p: Vector2<f64>| {
            let d = o.rotate_vector(&K.bearing(&p));
            angle(d, h - c)
        };
        let hp = 1e-3;
        let dalpha = (ray_angle(uv + e * hp) - ray_angle(uv - e * hp)) / (2.0 * hp);
        let sj = sigma * dalpha.abs() * alpha_h.sin() / (alpha_o.sin() * theta.sin());
        info += 1.0 / (sj * sj);
    }
    1.0 / info.sqrt()
}

#[test]
fn depth_error_with_observer_noise_matches_parallax_prediction() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let sigma = 0.5;
    let n = 3000;
    let (mut sum_sine, mut sum_info) = (0.0, 0.0);
    let mut by_parallax: Vec<(f64, f64)> = Vec::new();
    for _ in 0..n {
        let s = scene(&mut rng, 3.0);
        let noisy: Vec<_> = s
            .obs
            .iter()
            .zip(&s.obs_uv)
            .map(|(o, uv)| {
                (
                    *o,
                    uv + Vector2::new(gauss(&mut rng), gauss(&mut rng)) * sigma,
                )
            })
            .collect();
        let p = triangulate_hosted(&K, &s.host, &s.host_uv, &noisy, None, &loose()).expect("ok");
        let rel = (p.p_host.z - s.p_host.z) / s.p_host.z;
        let pred = sine_rule_sigma(&s, sigma);
        sum_sine += (rel / pred).powi(2);
        // Gauss–Newton information at the truth: σ_ρ = σ / sqrt(Σ ‖∂r/∂ρ‖²).
        let rho = 1.0 / s.p_host.z;
        let b = K.bearing(&s.host_uv);
        let h: f64 = s
            .obs
            .iter()
            .zip(&s.obs_uv)
            .map(|(o, uv)| {
                let obs_from_host = o.inverse().compose(&s.host);
                let (_, j) =
                    inverse_depth_residual(&K, &obs_from_host, &b, rho, uv).expect("front");
                j.norm_squared()
            })
            .sum();
        sum_info += ((p.inv_depth - rho) * h.sqrt() / sigma).powi(2);
        by_parallax.push((s.parallax, rel.abs()));
    }
    let rms_sine = (sum_sine / n as f64).sqrt();
    let rms_info = (sum_info / n as f64).sqrt();
    // Low-parallax points have larger relative depth errors than high-parallax ones.
    by_parallax.sort_by(|a, b| a.0.total_cmp(&b.0));
    let third = n / 3;
    let mean = |v: &[(f64, f64)]| v.iter().map(|x| x.1).sum::<f64>() / v.len() as f64;
    let low = mean(&by_parallax[..third]);
    let high = mean(&by_parallax[n - third..]);
    println!(
        "0.5 px observer noise, {n} points: RMS(rel depth err / sine-rule sigma) = {rms_sine:.3}, \
         RMS((rho err) / GN sigma) = {rms_info:.3}; mean |rel err| low-parallax third {low:.4}, \
         high third {high:.4}"
    );
    // With 3000 samples the RMS of a unit normal is within ±4% at ~4σ.
    assert!((0.93..1.07).contains(&rms_sine), "{rms_sine}");
    assert!((0.93..1.07).contains(&rms_info), "{rms_info}");
    assert!(low > 2.0 * high, "low {low} high {high}");
}

#[test]
fn depth_error_with_noise_in_every_pixel_matches_first_order_propagation() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let sigma = 0.5;
    let n = 2000;
    let mut sum = 0.0;
    let mut accepted_default = 0;
    for _ in 0..n {
        let s = scene(&mut rng, 3.0);
        let obs = s.observations();
        // Predicted σ of the estimated depth: σ·‖∂z/∂(all six pixel coordinates)‖, with the
        // gradient of the estimator itself by central differences at the noise-free input.
        let depth = |host_uv: Vector2<f64>, obs: &[(SE3, Vector2<f64>)]| {
            triangulate_hosted(&K, &s.host, &host_uv, obs, None, &loose())
                .expect("ok")
                .p_host
                .z
        };
        let hp = 1e-4;
        let mut grad2 = 0.0;
        for axis in 0..2 {
            let d = Vector2::from_fn(|i, _| if i == axis { hp } else { 0.0 });
            let g = (depth(s.host_uv + d, &obs) - depth(s.host_uv - d, &obs)) / (2.0 * hp);
            grad2 += g * g;
            for j in 0..obs.len() {
                let (mut plus, mut minus) = (obs.clone(), obs.clone());
                plus[j].1 += d;
                minus[j].1 -= d;
                let g = (depth(s.host_uv, &plus) - depth(s.host_uv, &minus)) / (2.0 * hp);
                grad2 += g * g;
            }
        }
        let pred = sigma * grad2.sqrt();
        let mut noise = || Vector2::new(gauss(&mut rng), gauss(&mut rng)) * sigma;
        let host_uv = s.host_uv + noise();
        let noisy: Vec<_> = obs.iter().map(|(o, uv)| (*o, uv + noise())).collect();
        let z = depth(host_uv, &noisy);
        sum += ((z - s.p_host.z) / pred).powi(2);
        let default = TriangulationParams {
            min_depth: 1e-3,
            max_depth: 1e3,
            ..TriangulationParams::default()
        };
        if triangulate_hosted(&K, &s.host, &host_uv, &noisy, None, &default).is_ok() {
            accepted_default += 1;
        }
    }
    let rms = (sum / n as f64).sqrt();
    let accepted = accepted_default as f64 / n as f64;
    println!(
        "0.5 px noise in all pixels, {n} points: RMS(depth err / propagated sigma) = {rms:.3}; \
         accepted with the 2 px gate: {:.1}%",
        100.0 * accepted
    );
    assert!((0.92..1.08).contains(&rms), "{rms}");
    // Residuals after fitting 1 of 6 coordinates: ‖r‖ rarely reaches 2 px = 4σ.
    assert!(accepted > 0.97, "{accepted}");
}

#[test]
fn point_behind_the_host_is_rejected_by_depth() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..100 {
        let s = scene(&mut rng, 3.0);
        // Mirror the point through the host centre: behind the host, with the same host pixel
        // (plain pinhole formula, z < 0). An observer further back, facing the same way, sees
        // it in front of itself.
        let p_behind = -s.p_host;
        let o = SE3::from_parts(
            s.host.rotation,
            s.host.act(&(p_behind * 2.0 + Vector3::new(0.3, -0.2, 0.0))),
        );
        let uv = K
            .project(&o.inverse().act(&s.host.act(&p_behind)))
            .expect("in front");
        let r = triangulate_hosted(&K, &s.host, &s.host_uv, &[(o, uv)], None, &loose());
        match r {
            Err(TriangulationReject::Depth(d)) => {
                assert!(
                    (d - p_behind.z).abs() < 1e-6 * s.p_host.z,
                    "{d} vs {}",
                    p_behind.z
                )
            }
            other => panic!("expected Depth, got {other:?}"),
        }
    }
}

#[test]
fn point_behind_an_observer_is_rejected() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut tested = 0;
    while tested < 100 {
        let s = scene(&mut rng, 3.0);
        let x = s.host.act(&s.p_host);
        // An observer placed beyond the point on the host ray, looking back the same way: the
        // point is behind it. Its pixel is written with the plain formula (z < 0).
        let far = s.host.act(&(s.p_host * 1.5 + Vector3::new(0.3, -0.2, 0.0)));
        let o = SE3::from_parts(s.host.rotation, far);
        let p = o.inverse().act(&x);
        assert!(p.z < 0.0);
        let uv = Vector2::new(K.fx * p.x / p.z + K.cx, K.fy * p.y / p.z + K.cy);
        let obs = vec![(o, uv)];
        match triangulate_hosted(&K, &s.host, &s.host_uv, &obs, None, &loose()) {
            Err(TriangulationReject::BehindObserver { observer, depth }) => {
                assert_eq!(observer, 0);
                assert!((depth - p.z).abs() < 1e-6 * p.z.abs(), "{depth} vs {}", p.z);
                tested += 1;
            }
            // Ray parallax can be small when the observer sits almost on the host ray.
            Err(TriangulationReject::Parallax(_)) => {}
            other => panic!("expected BehindObserver, got {other:?}"),
        }
    }
}

#[test]
fn pure_rotation_is_rejected_by_parallax() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let params = TriangulationParams::default();
    for trial in 0..200 {
        let s = scene(&mut rng, 0.0);
        let x = s.host.act(&s.p_host);
        // Observers rotated about the host centre: zero baseline.
        let obs: Option<Vec<_>> = (0..2)
            .map(|_| {
                let o = s.host.compose(&random_pose(&mut rng, 0.0, 0.15));
                K.project(&o.inverse().act(&x)).map(|uv| {
                    // Half the trials carry 0.5 px noise.
                    let n = if trial % 2 == 0 { 0.0 } else { 0.5 };
                    (o, uv + Vector2::new(gauss(&mut rng), gauss(&mut rng)) * n)
                })
            })
            .collect();
        let Some(obs) = obs else { continue };
        match triangulate_hosted(&K, &s.host, &s.host_uv, &obs, None, &params) {
            Err(TriangulationReject::Parallax(deg)) => assert!(deg < params.min_parallax_deg),
            other => panic!("expected Parallax, got {other:?}"),
        }
    }
    // A point at (near) infinity with a real baseline is rejected the same way.
    let s = scene(&mut rng, 3.0);
    let far = s.p_host.normalize() * 1e6;
    let x = s.host.act(&far);
    let obs: Vec<_> = s
        .obs
        .iter()
        .map(|o| (*o, K.project(&o.inverse().act(&x)).expect("front")))
        .collect();
    assert!(matches!(
        triangulate_hosted(&K, &s.host, &K.project(&far).unwrap(), &obs, None, &params),
        Err(TriangulationReject::Parallax(_))
    ));
}

#[test]
fn outlier_observation_is_rejected_by_reprojection() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let params = TriangulationParams {
        min_depth: 1e-3,
        max_depth: 1e3,
        ..TriangulationParams::default()
    };
    for _ in 0..200 {
        let s = scene(&mut rng, 3.0);
        let mut obs = s.observations();
        let bad = rng.random_range(0..obs.len());
        // Shift the pixel across the epipolar line (which a depth change cannot explain).
        let x = s.host.act(&s.p_host);
        let o = obs[bad].0.inverse();
        let along = K
            .project(&o.act(&(x + (x - s.host.translation) * 1e-4)))
            .unwrap()
            - obs[bad].1;
        let across = Vector2::new(-along.y, along.x).normalize();
        let shift = rng.random_range(3.0..30.0);
        obs[bad].1 += across * shift;
        match triangulate_hosted(&K, &s.host, &s.host_uv, &obs, None, &params) {
            Err(TriangulationReject::Reprojection(e)) => {
                assert!(e >= 0.99 * shift, "error {e} < shift {shift}")
            }
            other => panic!("expected Reprojection, got {other:?}"),
        }
    }
}

#[test]
fn analytic_derivative_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut worst: f64 = 0.0;
    let mut cases: Vec<(SE3, f64)> = Vec::new();
    for _ in 0..200 {
        cases.push((random_pose(&mut rng, 1.0, 0.3), rng.random_range(0.05..5.0)));
    }
    // Hard cases: a point at (almost) infinity, pure forward motion, a very near point.
    cases.push((random_pose(&mut rng, 1.0, 0.3), 1e-7));
    cases.push((
        SE3::from_parts(Default::default(), Vector3::new(0.0, 0.0, -0.5)),
        0.4,
    ));
    cases.push((random_pose(&mut rng, 0.1, 0.1), 20.0));
    for (obs_from_host, rho) in cases {
        let uv = Vector2::new(rng.random_range(0.0..WIDTH), rng.random_range(0.0..HEIGHT));
        let b = K.bearing(&uv);
        let target = Vector2::new(300.0, 200.0);
        let Some((_, j)) = inverse_depth_residual(&K, &obs_from_host, &b, rho, &target) else {
            continue;
        };
        // Step sized to the homogeneous point q = R·b + ρ·t: ρ·t moves by 1e-5·‖R·b‖.
        let h = 1e-5 * b.norm() / obs_from_host.translation.norm();
        let r = |x: f64| {
            inverse_depth_residual(&K, &obs_from_host, &b, x, &target)
                .expect("front")
                .0
        };
        // Fourth-order central differences: points close to an observer's image plane make
        // ∂r/∂ρ steep, where the plain 2-point stencil's O(h²) error shows.
        let fd =
            (8.0 * (r(rho + h) - r(rho - h)) - (r(rho + 2.0 * h) - r(rho - 2.0 * h))) / (12.0 * h);
        let err = (fd - j).norm() / (1.0 + j.norm());
        worst = worst.max(err);
        assert!(err < 1e-7, "analytic {j:?} vs fd {fd:?}");
    }
    println!(
        "d residual / d rho: worst |analytic - 4th-order central FD| / (1 + |J|) = {worst:.2e}"
    );
}

#[test]
fn batch_matches_single_point_calls() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let s = scene(&mut rng, 3.0);
    let params = TriangulationParams {
        min_depth: 1e-3,
        max_depth: 1e3,
        ..TriangulationParams::default()
    };
    let mut tracks = Vec::new();
    let mut expected = Vec::new();
    for i in 0..50 {
        let p_host = Vector3::new(
            rng.random_range(-2.0..2.0),
            rng.random_range(-1.5..1.5),
            rng.random_range(1.0..8.0),
        );
        let x = s.host.act(&p_host);
        let host_uv = K.project(&p_host).unwrap();
        // Some tracks are seen by one neighbour only, some carry an outlier.
        let mut observations: Vec<(usize, Vector2<f64>)> = s
            .obs
            .iter()
            .enumerate()
            .filter(|(j, _)| i % 3 != 0 || *j == 1)
            .filter_map(|(j, o)| K.project(&o.inverse().act(&x)).map(|uv| (j, uv)))
            .collect();
        if i % 7 == 0
            && let Some(first) = observations.first_mut()
        {
            first.1 += Vector2::new(25.0, -15.0);
        }
        let single: Vec<_> = observations.iter().map(|&(j, uv)| (s.obs[j], uv)).collect();
        expected.push(triangulate_hosted(
            &K, &s.host, &host_uv, &single, None, &params,
        ));
        tracks.push(HostedTrack {
            host_uv,
            observations,
            init_inv_depth: None,
        });
    }
    tracks.push(HostedTrack {
        host_uv: s.host_uv,
        observations: vec![(5, s.obs_uv[0])],
        init_inv_depth: None,
    });
    expected.push(Err(TriangulationReject::UnknownObserver {
        index: 5,
        observers: 2,
    }));
    let got = triangulate_many(&K, &s.host, &s.obs, &tracks, &params);
    assert_eq!(got.len(), expected.len());
    for (g, e) in got.iter().zip(&expected) {
        match (g, e) {
            (Ok(a), Ok(b)) => assert!((a.p_host - b.p_host).norm() < 1e-9 * b.p_host.norm()),
            (a, b) => assert_eq!(a, b),
        }
    }
    assert!(got.iter().filter(|r| r.is_ok()).count() > 20);
}
