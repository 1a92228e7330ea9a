//! Stand-alone front end for this crate's commands (the `loopd` binary wires the same types):
//!
//! ```text
//! cargo run --release -p loopd-place --example place -- describe IMG --backend disk-vlad --vocab V
//! cargo run --release -p loopd-place --example place -- vocab build --images DIR --out V --backend disk-vlad
//! cargo run --release -p loopd-place --example place -- vpr --db DIR --query DIR --gt CSV --backend disk-vlad --vocab V
//! ```

use clap::Parser;
use loopd_place::cli::{
    DescribeArgs, EvalVprArgs, VocabCommand, run_describe, run_eval_vpr, run_vocab,
};

#[derive(Parser)]
enum Cmd {
    /// Describe one image.
    Describe(DescribeArgs),
    /// Vocabulary commands.
    #[command(subcommand)]
    Vocab(VocabCommand),
    /// Recall@k of a database / query split.
    Vpr(EvalVprArgs),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    match Cmd::parse() {
        Cmd::Describe(a) => run_describe(a),
        Cmd::Vocab(c) => run_vocab(c),
        Cmd::Vpr(a) => run_eval_vpr(a),
    }
}
