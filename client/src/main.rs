//! `loopd-client`: stream an image sequence or a bag to a loopd server, or run odometry alone.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "loopd-client", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Stream a dataset's frames with poses from a trajectory file to a loopd server.
    Stream(loopd_client::commands::stream::StreamArgs),
    /// Run odometry on a dataset, stream its keyframes to a loopd server and apply its corrections.
    Run(loopd_client::commands::run::RunArgs),
    /// Run odometry alone on a dataset and write its trajectory (TUM format).
    Vo(loopd_client::vo::cli::VoArgs),
    /// List a bag's topics (ROS 1 .bag, ROS 2 .db3 / .mcap, MCAP) and those the commands would read.
    Topics(loopd_client::commands::topics::TopicsArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_env("RUST_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match cli.command {
        Command::Stream(args) => loopd_client::commands::stream::run(args),
        Command::Run(args) => loopd_client::commands::run::run(args),
        Command::Vo(args) => loopd_client::vo::cli::run(args),
        Command::Topics(args) => loopd_client::commands::topics::run(args),
    }
}
