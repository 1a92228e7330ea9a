//! The `loopd` command: `serve` runs the server; the other subcommands are offline tools.

use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

use loopd::config::{Config, LogFormat, Overrides};

#[derive(Parser)]
#[command(name = "loopd", version, about = "Loop-closure server for monocular visual SLAM")]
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
}

fn init_logging(format: LogFormat, filter: &str) {
    let filter = EnvFilter::try_from_env("RUST_LOG").unwrap_or_else(|_| EnvFilter::new(filter));
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

fn serve(overrides: Overrides) -> anyhow::Result<()> {
    let config = Config::resolve(&overrides)?;
    init_logging(config.log.format, &config.log.filter);
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let server = loopd::server::start(&config).await?;
        // One line on stdout that tools and tests can read to find the bound ports.
        println!(
            "{}",
            serde_json::json!({ "event": "listening", "grpc": server.grpc_addr.to_string(), "http": server.http_addr.to_string() })
        );
        loopd::server::termination_signal().await;
        tracing::info!("signal received; finishing in-flight requests");
        server.shutdown().await;
        Ok::<_, anyhow::Error>(())
    })
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve(o) => serve(o),
        Command::DefaultConfig => {
            print!("{}", loopd::config::DEFAULT_TOML);
            Ok(())
        }
    }
}
