//! Loop logic as plain values: no threads, no store, no tokio. The pipeline (`crate::pipeline`)
//! runs it; everything here is testable alone.
//!
//! ```text
//! retrieved hits ─▶ candidates (exclusion, suppression) ─▶ decision (threshold, streak)
//!   ─▶ verify (lift, match, RANSAC-Umeyama Sim(3), refine; two-view place check) ─▶ outcome
//!   ─▶ map_graph (components, alignment, odometry and loop edges) ─▶ statuses and revisions
//! ```
//!
//! [`graph`] holds the odometry model shared by the optimiser and trajectory reads; [`convert`]
//! the conversions between the domain's poses and the geometry crate's groups.

pub mod candidates;
pub mod convert;
pub mod decision;
pub mod graph;
pub mod map_graph;
pub mod threshold;
pub mod verify;

pub use candidates::{
    AcceptedLoop, Candidate, SelectionParams, Stamp, Streak, excluded, suppressed,
};
pub use decision::{Attempt, QueryDecision, QueryOutcome, SelectionState, decide};
pub use map_graph::{MapGraph, SessionChain};
pub use threshold::{
    ThresholdChange, ThresholdChangeReason, ThresholdMode, ThresholdState, Verdict,
};
