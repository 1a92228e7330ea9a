//! The loop-closure pipeline end to end on real TUM fr1_rpy keyframes: the threshold state over
//! gRPC and HTTP across a restart, perceptual aliasing that must not corrupt the trajectory, and
//! a server killed during an optimisation.
//!
//! The networks are the real DISK and LightGlue (weights from tools/fetch-models.sh) at full
//! resolution (triangulation needs it: at 320 px DISK's keypoints are too few and too coarse for
//! the 2 px gate). To keep CI on two cores within minutes the sessions are short, the temporal
//! exclusion is 10 keyframes, and the vocabulary is a small disk-vlad one trained here on Gardens
//! Point (another dataset).
//!
//! One file per topic; the shared helpers are in `support.rs`.

mod aliasing;
mod client_run;
mod inter_session;
mod map_archive;
mod optimisation_crash;
mod readiness;
mod support;
mod threshold;
mod two_view;
mod xfeat;
