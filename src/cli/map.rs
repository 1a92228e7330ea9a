//! `loopd map list|export|import|inspect` and `loopd backup`, on the data directory. Reading
//! commands (list, export, backup) are safe while the server runs: each reads one consistent
//! snapshot (SQLite WAL). Import writes a new map: run it with the server stopped, or restart
//! the server afterwards, so that it describes the imported keyframes again where their
//! descriptors come from another model. Renaming, deleting and moving go through the running
//! server's API (`PATCH`/`DELETE /v1/maps/{id}`, `POST /v1/sessions/{id}/move`, or gRPC), which
//! also updates its caches.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Args, Subcommand};

use super::token::{DataDir, open};
use crate::store::Store;

/// `loopd map ...`.
#[derive(Subcommand)]
pub enum MapCommand {
    /// List the maps with their sessions, keyframes, loops and stored bytes.
    List(ListArgs),
    /// Write one map into a self-contained archive file (a SQLite file with a manifest).
    Export(ExportArgs),
    /// Load a map archive into this data directory (the server stopped, or restarted after).
    Import(ImportArgs),
    /// Print what a map archive holds, without importing it.
    Inspect(InspectArgs),
}

/// `loopd map list`.
#[derive(Args)]
pub struct ListArgs {
    #[command(flatten)]
    pub dir: DataDir,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `loopd map export`.
#[derive(Args)]
pub struct ExportArgs {
    /// The map's name.
    pub map: String,
    /// The archive file to write (replaced if it exists).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub dir: DataDir,
}

/// `loopd map import`.
#[derive(Args)]
pub struct ImportArgs {
    /// The archive file (from `loopd map export`).
    pub archive: PathBuf,
    /// Import the map under this name instead of its own.
    #[arg(long = "as")]
    pub rename: Option<String>,
    #[command(flatten)]
    pub dir: DataDir,
}

/// `loopd map inspect`.
#[derive(Args)]
pub struct InspectArgs {
    /// The archive file.
    pub archive: PathBuf,
}

/// `loopd backup`.
#[derive(Args)]
pub struct BackupArgs {
    /// The backup file to write (replaced if it exists): a SQLite database, restored by copying
    /// it to `DATA_DIR/loopd.sqlite3` with the server stopped.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub dir: DataDir,
}

fn print_json(v: &impl serde::Serialize) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

/// Runs a `loopd map` subcommand.
pub fn run(cmd: MapCommand) -> anyhow::Result<()> {
    match cmd {
        MapCommand::List(a) => {
            let maps = open(&a.dir, false)?.map_summaries(None)?;
            if a.json {
                return print_json(&maps);
            }
            println!(
                "{:<32} {:>8} {:>10} {:>8} {:>12}",
                "map", "sessions", "keyframes", "loops", "stored MiB"
            );
            for m in maps {
                println!(
                    "{:<32} {:>8} {:>10} {:>8} {:>12.1}",
                    m.name,
                    m.sessions,
                    m.keyframes,
                    m.loops,
                    m.stored_bytes as f64 / (1 << 20) as f64
                );
            }
            Ok(())
        }
        MapCommand::Export(a) => {
            let store = open(&a.dir, false)?;
            let info = store
                .export_map(&a.map, &a.out)
                .with_context(|| format!("exporting map `{}`", a.map))?;
            tracing::info!(map = %a.map, out = %a.out.display(), "map exported");
            print_json(&info)
        }
        MapCommand::Import(a) => {
            let store = open(&a.dir, true)?;
            let info = store
                .import_map(&a.archive, a.rename.as_deref())
                .with_context(|| format!("importing {}", a.archive.display()))?;
            tracing::info!(map = %info.map, "map imported; restart a running server so that it loads it");
            print_json(&info)
        }
        MapCommand::Inspect(a) => print_json(&Store::inspect_archive(&a.archive)?),
    }
}

/// Runs `loopd backup`.
pub fn backup(a: BackupArgs) -> anyhow::Result<()> {
    let store = open(&a.dir, false)?;
    let t = std::time::Instant::now();
    let bytes = store
        .backup(&a.out)
        .with_context(|| format!("backing up to {}", a.out.display()))?;
    print_json(&serde_json::json!({
        "out": a.out,
        "bytes": bytes,
        "seconds": t.elapsed().as_secs_f64(),
    }))
}
