//! Umeyama on clean and degenerate input; RANSAC with outliers and on pure noise.

use loopd_geometry::{
    GeometryError, InlierTest, RansacParams, Sim3, Vector7, ransac_sim3, umeyama,
};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_sim3(rng: &mut ChaCha8Rng) -> Sim3 {
    let xi = Vector7::from_fn(|k, _| match k {
        0..=2 => rng.random_range(-5.0..5.0),
        3..=5 => rng.random_range(-1.5..1.5),
        _ => rng.random_range(-2.0..2.0),
    });
    Sim3::exp(&xi)
}

fn cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<Vector3<f64>> {
    // Camera-frame points 2–10 m in front of the camera.
    (0..n)
        .map(|_| {
            Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(2.0..10.0),
            )
        })
        .collect()
}

fn sim3_distance(a: &Sim3, b: &Sim3) -> f64 {
    a.inverse().compose(b).log().norm()
}

#[test]
fn umeyama_recovers_random_sim3_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..100 {
        let truth = random_sim3(&mut rng);
        let src = cloud(&mut rng, 20);
        let tgt: Vec<_> = src.iter().map(|p| truth.act(p)).collect();
        let est = umeyama(&src, &tgt, true).unwrap();
        assert!(sim3_distance(&est, &truth) < 1e-9, "{est:?} vs {truth:?}");
        // Without scale on a rigid transform.
        let rigid = Sim3 {
            scale: 1.0,
            ..truth
        };
        let tgt: Vec<_> = src.iter().map(|p| rigid.act(p)).collect();
        let est = umeyama(&src, &tgt, false).unwrap();
        assert_eq!(est.scale, 1.0);
        assert!(sim3_distance(&est, &rigid) < 1e-9);
    }
    // Coplanar points are fine (rank 2).
    let src: Vec<_> = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [1.0, 1.0, 0.0],
    ]
    .iter()
    .map(|v| Vector3::from(*v))
    .collect();
    let t = random_sim3(&mut rng);
    let tgt: Vec<_> = src.iter().map(|p| t.act(p)).collect();
    assert!(sim3_distance(&umeyama(&src, &tgt, true).unwrap(), &t) < 1e-9);
}

#[test]
fn umeyama_rejects_degenerate_input() {
    let p = |x: f64, y: f64, z: f64| Vector3::new(x, y, z);
    let two = vec![p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0)];
    assert_eq!(
        umeyama(&two, &two, true),
        Err(GeometryError::TooFewPoints(2))
    );
    let line: Vec<_> = (0..10)
        .map(|k| p(k as f64, 2.0 * k as f64, -(k as f64)))
        .collect();
    assert!(matches!(
        umeyama(&line, &line, true),
        Err(GeometryError::Collinear { .. })
    ));
    let same = vec![p(1.0, 2.0, 3.0); 5];
    assert_eq!(
        umeyama(&same, &line[..5], true),
        Err(GeometryError::ZeroVariance)
    );
    assert!(matches!(
        umeyama(&line, &line[..4], true),
        Err(GeometryError::LengthMismatch { .. })
    ));
}

/// `(truth, source, target, is_inlier)`.
type Problem = (Sim3, Vec<Vector3<f64>>, Vec<Vector3<f64>>, Vec<bool>);

/// Correspondences with a fraction of outliers (random points of the same cloud), 1 mm noise.
fn problem(seed: u64, n: usize, outlier_ratio: f64) -> Problem {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = Sim3::exp(&Vector7::from_column_slice(&[
        0.3, -0.2, 0.5, 0.05, 0.2, -0.1, 0.4,
    ]));
    let src = cloud(&mut rng, n);
    let mut is_in = vec![true; n];
    let tgt = src
        .iter()
        .enumerate()
        .map(|(k, p)| {
            if (k as f64) < outlier_ratio * n as f64 {
                is_in[k] = false;
                truth.act(&cloud(&mut rng, 1)[0])
            } else {
                truth.act(p) + Vector3::from_fn(|_, _| rng.random_range(-1e-3..1e-3))
            }
        })
        .collect();
    (truth, src, tgt, is_in)
}

#[test]
fn ransac_finds_truth_with_50_and_80_percent_outliers() {
    for (ratio, iterations) in [(0.5, 400), (0.8, 1000)] {
        let (truth, src, tgt, is_in) = problem(11, 1000, ratio);
        let params = RansacParams {
            iterations,
            ..RansacParams::default()
        };
        let res = ransac_sim3(&src, &tgt, &params).unwrap();
        let model = res.model.expect("model");
        let d = sim3_distance(&model, &truth);
        let true_in = is_in.iter().filter(|b| **b).count();
        let wrong = res
            .inliers
            .iter()
            .zip(&is_in)
            .filter(|(a, b)| **a && !**b)
            .count();
        println!(
            "outliers {ratio}: dist {d:e}, inliers {} of {true_in} true, {wrong} false, iters {}",
            res.num_inliers, res.iterations
        );
        assert!(d < 1e-3, "model off by {d}");
        assert!(res.num_inliers >= (true_in as f64 * 0.97) as usize);
        assert!(wrong <= true_in / 50, "{wrong} outliers accepted");
    }
}

#[test]
fn ransac_returns_no_model_on_pure_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let src = cloud(&mut rng, 1000);
    let tgt = cloud(&mut rng, 1000);
    let res = ransac_sim3(&src, &tgt, &RansacParams::default()).unwrap();
    assert!(
        res.model.is_none(),
        "found a model with {} inliers",
        res.num_inliers
    );
    assert!(res.inliers.iter().all(|b| !b));
    assert_eq!(res.iterations, 400);
}

#[test]
fn ransac_reprojection_test_is_scale_free() {
    let (truth, src, tgt, _) = problem(13, 500, 0.5);
    let params = RansacParams {
        inlier_test: InlierTest::Reprojection {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            max_px: 2.0,
        },
        ..RansacParams::default()
    };
    let a = ransac_sim3(&src, &tgt, &params).unwrap();
    // Rescale the target cloud by 7: same inliers, scale × 7.
    let tgt7: Vec<_> = tgt.iter().map(|p| p * 7.0).collect();
    let b = ransac_sim3(&src, &tgt7, &params).unwrap();
    assert_eq!(a.inliers, b.inliers);
    assert!((b.model.unwrap().scale / a.model.unwrap().scale - 7.0).abs() < 1e-9);
    assert!(sim3_distance(&a.model.unwrap(), &truth) < 1e-3);
    assert!(matches!(
        ransac_sim3(&src[..2], &tgt[..2], &params),
        Err(GeometryError::TooFewPoints(2))
    ));
}
