//! Timestamp association exactly as evo's `sync.associate_trajectories` (nearest time).
//!
//! Start from the trajectory with fewer poses (the estimate counts as longer only if strictly
//! longer, so with equal lengths the estimate is the short one, as in evo). For
//! each of its stamps, find the nearest stamp of the other trajectory: by binary search
//! (`searchsorted(side="right")`, preferring the upper neighbour only if strictly closer) when
//! the other's stamps are sorted, else by `argmin` (first minimum). Keep the pair if `|Δt| ≤
//! max_diff`. A pose of the long trajectory may be used twice. Both results follow the short
//! trajectory's order.

use crate::error::EvalError;
use crate::trajectory::Trajectory;

/// evo's `matching_time_indices(stamps_1, stamps_2, max_diff, offset_2)`.
pub fn matching_time_indices(
    s1: &[f64],
    s2: &[f64],
    max_diff: f64,
    offset_2: f64,
) -> (Vec<usize>, Vec<usize>) {
    let s2: Vec<f64> = s2.iter().map(|s| s + offset_2).collect();
    let (mut m1, mut m2) = (Vec::new(), Vec::new());
    if s2.is_empty() {
        return (m1, m2);
    }
    let sorted = s2.windows(2).all(|w| w[1] - w[0] >= 0.0);
    for (i1, &t) in s1.iter().enumerate() {
        if !sorted {
            let (mut best, mut best_d) = (0, f64::INFINITY);
            for (k, s) in s2.iter().enumerate() {
                let d = (s - t).abs();
                if d < best_d {
                    best = k;
                    best_d = d;
                }
            }
            if best_d <= max_diff {
                m1.push(i1);
                m2.push(best);
            }
            continue;
        }
        if t < s2[0] - max_diff || t > s2[s2.len() - 1] + max_diff {
            continue;
        }
        let mut i2 = s2.partition_point(|&s| s <= t);
        if i2 >= s2.len() {
            i2 = s2.len() - 1;
        }
        let diff_ub = s2[i2] - t;
        let diff_lb = if i2 > 0 {
            t - s2[i2 - 1]
        } else {
            f64::INFINITY
        };
        let best = if diff_ub <= max_diff && diff_ub < diff_lb {
            i2
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            i2 - 1
        } else {
            continue;
        };
        m1.push(i1);
        m2.push(best);
    }
    (m1, m2)
}

/// Associates `(reference, estimate)` as evo does; returns the reduced pair in the same roles.
///
/// Unstamped trajectories (KITTI) are associated by row and must have equal length.
pub fn associate(
    reference: &Trajectory,
    estimate: &Trajectory,
    max_diff: f64,
    offset_2: f64,
) -> Result<(Trajectory, Trajectory), EvalError> {
    let (s_ref, s_est) = match (&reference.stamps, &estimate.stamps) {
        (None, None) => {
            if reference.len() != estimate.len() {
                return Err(EvalError::LengthMismatch(reference.len(), estimate.len()));
            }
            return Ok((reference.clone(), estimate.clone()));
        }
        (Some(a), Some(b)) => (a, b),
        _ => return Err(EvalError::MixedStamps),
    };
    let second_longer = estimate.len() > reference.len();
    let (short, long, s_short, s_long) = if second_longer {
        (reference, estimate, s_ref, s_est)
    } else {
        (estimate, reference, s_est, s_ref)
    };
    let off = if second_longer { offset_2 } else { -offset_2 };
    let (i_short, i_long) = matching_time_indices(s_short, s_long, max_diff, off);
    if i_short.is_empty() {
        return Err(EvalError::NoMatches { max_diff });
    }
    let short = short.reduce_to_ids(&i_short);
    let long = long.reduce_to_ids(&i_long);
    Ok(if second_longer {
        (short, long)
    } else {
        (long, short)
    })
}
