//! Trajectory evaluation equal to evo: readers for TUM, KITTI and EuRoC, timestamp association,
//! Umeyama alignment, APE and RPE statistics, and trajectory plots.
//!
//! Poses are `world_from_body`. Numbers match evo 1.38.1 (`evo_ape`, `evo_rpe`) to rounding; see
//! the crate tests, which replay `traj_eval_vectors/expected/expected_results.json`.

pub mod associate;
pub mod cli;
pub mod error;
pub mod loops;
pub mod metrics;
pub mod plot;
pub mod trajectory;

pub use associate::associate;
pub use error::EvalError;
pub use loops::{LoopReport, LoopThresholds, Verdict, judge_loops};
pub use metrics::{
    Alignment, DeltaUnit, MetricResult, PairSelection, PoseRelation, Stats, ape_translation, rpe,
};
pub use trajectory::{Trajectory, read_euroc_csv, read_kitti, read_tum};
