//! The `loopd` command: `serve` runs the server; the other subcommands are offline tools.

use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

use loopd::config::{Config, LogFormat, Overrides};

/// The networks allocate large tensor buffers per operation. glibc's malloc maps each one fresh
/// and unmaps it on free, so every first touch page-faults; mimalloc keeps freed pages for reuse.
/// DINOv2 S/14 at 448²: 613 ms with glibc, 466 ms with mimalloc (`bench_dinov2`, same build). Peak
/// memory of the DISK + LightGlue bench rises from 877 to ~1080 MiB. The client's odometry gained
/// nothing (30.5 FPS either way) and keeps the system allocator. `main` also keeps freed memory
/// mapped ([`loopd_features::allocator`]): mimalloc's default returns it to the OS a second
/// after it is freed, and DISK's next feature maps then fault every page in again.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "loopd",
    version,
    about = "Loop-closure server for monocular visual SLAM"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the gRPC and HTTP server.
    Serve(Overrides),
    /// Print the default configuration (deploy/loopd.toml).
    DefaultConfig,
    /// Evaluate trajectories (as evo: ate, rpe, plot) and place recognition (vpr).
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Local features: DISK keypoints matched by LightGlue.
    Features(loopd_features::cli::FeaturesArgs),
    /// Compute the global place descriptor of an image.
    Describe(loopd_place::cli::DescribeArgs),
    /// Build place-recognition vocabularies (VLAD centres or a bag-of-words tree).
    #[command(subcommand)]
    Vocab(loopd_place::cli::VocabCommand),
    /// Pose graphs as g2o files: optimise one offline, or export the server's.
    #[command(subcommand)]
    Graph(loopd::cli::graph::GraphCommand),
    /// Bearer tokens: create, list, revoke (on the data directory, or a server's admin API).
    #[command(subcommand)]
    Token(loopd::cli::token::TokenCommand),
    /// Maps on the data directory: list, export to an archive, import one, inspect one.
    #[command(subcommand)]
    Map(loopd::cli::map::MapCommand),
    /// Copy the whole store into one file, consistently, also while the server runs.
    Backup(loopd::cli::map::BackupArgs),
    /// Ask the local server's /readyz (or /livez), over TLS when configured: exit 0 when healthy
    /// (for container HEALTHCHECKs and exec probes).
    Healthcheck(Box<loopd::cli::healthcheck::HealthcheckArgs>),
}

/// `loopd eval ...`.
#[derive(Subcommand)]
enum EvalCommand {
    #[command(flatten)]
    Trajectory(loopd_eval::cli::EvalCommand),
    /// Place-recognition recall@k on an image database with ground truth (Gardens Point format).
    Vpr(Box<loopd_place::cli::EvalVprArgs>),
}

fn init_logging(format: LogFormat, filter: &str) {
    let filter = EnvFilter::try_from_env("RUST_LOG").unwrap_or_else(|_| EnvFilter::new(filter));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

fn serve(overrides: Overrides) -> anyhow::Result<()> {
    let config = Config::resolve(&overrides)?;
    init_logging(config.log.format, &config.log.filter);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let server = loopd::server::start(&config).await?;
        // One line on stdout that tools and tests can read to find the bound ports.
        println!(
            "{}",
            serde_json::json!({ "event": "listening", "grpc": server.grpc_addr.to_string(), "http": server.http_addr.to_string() })
        );
        let failure = tokio::select! {
            _ = loopd::server::termination_signal() => {
                tracing::info!("signal received; finishing in-flight requests");
                None
            }
            e = server.pipeline_failure() => Some(e),
        };
        server.shutdown().await;
        match failure {
            None => Ok::<_, anyhow::Error>(()),
            Some(e) => Err(anyhow::anyhow!(
                "cannot start the loop-closure pipeline: {e} (check [pipeline] and the weights, or set [pipeline] backend = \"none\")"
            )),
        }
    })
}

fn main() -> anyhow::Result<()> {
    loopd_features::allocator::keep_freed_memory();
    let cli = Cli::parse();
    match cli.command {
        Command::Serve(o) => serve(o),
        Command::DefaultConfig => {
            print!("{}", loopd::config::DEFAULT_TOML);
            Ok(())
        }
        Command::Eval(EvalCommand::Trajectory(cmd)) => loopd_eval::cli::run(cmd),
        Command::Eval(EvalCommand::Vpr(args)) => {
            init_logging(LogFormat::Text, "warn");
            loopd_place::cli::run_eval_vpr(*args)
        }
        Command::Features(args) => {
            init_logging(LogFormat::Text, "warn");
            loopd_features::cli::run(args)
        }
        Command::Describe(args) => {
            init_logging(LogFormat::Text, "warn");
            loopd_place::cli::run_describe(args)
        }
        Command::Vocab(cmd) => {
            init_logging(LogFormat::Text, "warn");
            loopd_place::cli::run_vocab(cmd)
        }
        Command::Graph(cmd) => {
            init_logging(LogFormat::Text, "warn");
            loopd::cli::graph::run(cmd)
        }
        Command::Healthcheck(args) => loopd::cli::healthcheck::run(*args),
        Command::Token(cmd) => {
            init_logging(LogFormat::Text, "warn");
            loopd::cli::token::run(cmd)
        }
        Command::Map(cmd) => {
            init_logging(LogFormat::Text, "warn");
            loopd::cli::map::run(cmd)
        }
        Command::Backup(args) => {
            init_logging(LogFormat::Text, "warn");
            loopd::cli::map::backup(args)
        }
    }
}
