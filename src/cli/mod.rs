//! Offline subcommands of the `loopd` binary that need the server's crate (its store and its
//! graph assembly); the others live with the crates they drive (`loopd_features::cli`, ...).

pub mod graph;
pub mod healthcheck;
pub mod map;
pub mod token;
