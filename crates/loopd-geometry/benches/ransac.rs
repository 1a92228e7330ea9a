//! RANSAC benchmark: 2 000 correspondences with 50 % and 80 % outliers. Prints time and error.

use std::time::Instant;

use loopd_geometry::{RansacParams, Sim3, Vector7, ransac_sim3};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    println!(
        "{:>8} {:>9} {:>6} {:>8} {:>10} {:>12}",
        "points", "outliers", "iters", "inliers", "time_ms", "model_err"
    );
    for (ratio, iterations) in [(0.5, 400), (0.8, 400), (0.8, 1000)] {
        let n = 2000;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let truth = Sim3::exp(&Vector7::from_column_slice(&[
            0.3, -0.2, 0.5, 0.05, 0.2, -0.1, 0.4,
        ]));
        let mut pt = || {
            Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(2.0..10.0),
            )
        };
        let src: Vec<_> = (0..n).map(|_| pt()).collect();
        let tgt: Vec<_> = src
            .iter()
            .enumerate()
            .map(|(k, p)| {
                if (k as f64) < ratio * n as f64 {
                    truth.act(&pt())
                } else {
                    truth.act(p)
                }
            })
            .collect();
        let params = RansacParams {
            iterations,
            ..RansacParams::default()
        };
        let reps = 20;
        let t = Instant::now();
        let mut res = None;
        for _ in 0..reps {
            res = Some(ransac_sim3(&src, &tgt, &params).expect("ransac"));
        }
        let dt = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
        let res = res.expect("ran");
        let err = res
            .model
            .map_or(f64::NAN, |m| m.inverse().compose(&truth).log().norm());
        println!(
            "{n:>8} {ratio:>9} {:>6} {:>8} {dt:>10.3} {err:>12.3e}",
            res.iterations, res.num_inliers
        );
    }
}
