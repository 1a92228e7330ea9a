//! The subcommands of `loopd-client` that talk to a server.

pub mod run;
pub mod stream;
