//! Command-line entry points for the lead's `loopd` binary:
//! `loopd vocab build --kind bovw --images DIR... --out FILE` → [`VocabBuildArgs`] / [`run_vocab_build`]
//! (the `--kind` switch is the caller's), and `loopd eval vpr --backend bovw` → [`EvalVprArgs`] /
//! [`run_eval_vpr`].

use std::path::PathBuf;

use anyhow::Context;
use tracing::info;

use crate::eval::{eval_vpr, extract_all, list_images};
use crate::{OrbExtractor, OrbParams, Vocabulary, VocabularyParams};

/// `vocab build --kind bovw`: train a BoVW vocabulary on ORB features.
#[derive(Debug, Clone, clap::Args)]
pub struct VocabBuildArgs {
    /// Folders of training images (.jpg/.jpeg/.png directly inside).
    #[arg(long, num_args = 1.., required = true)]
    pub images: Vec<PathBuf>,
    /// Output vocabulary file (loopd BoVW binary format).
    #[arg(long)]
    pub out: PathBuf,
    /// Branching factor k.
    #[arg(long, default_value_t = 10)]
    pub branching: usize,
    /// Tree depth L.
    #[arg(long, default_value_t = 5)]
    pub levels: usize,
    /// ORB features per image.
    #[arg(long, default_value_t = 500)]
    pub features: usize,
    /// Use every n-th image of each folder.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Seed of the k-means++ draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `eval vpr --backend bovw`: recall@1/5/10.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalVprArgs {
    /// Database image folder.
    #[arg(long)]
    pub db: PathBuf,
    /// Query image folder.
    #[arg(long)]
    pub query: PathBuf,
    /// Ground truth CSV (`query_index,ref_indices`).
    #[arg(long)]
    pub gt: PathBuf,
    /// Vocabulary file from `vocab build --kind bovw`.
    #[arg(long)]
    pub vocab: PathBuf,
    /// ORB features per image.
    #[arg(long, default_value_t = 500)]
    pub features: usize,
}

/// Builds and saves a vocabulary.
pub fn run_vocab_build(args: &VocabBuildArgs) -> anyhow::Result<()> {
    let orb_params = OrbParams {
        n_features: args.features,
        ..OrbParams::default()
    };
    let orb = OrbExtractor::new(orb_params)?;
    let mut paths = Vec::new();
    for dir in &args.images {
        let list = list_images(dir)?;
        paths.extend(list.into_iter().step_by(args.stride.max(1)));
    }
    info!(images = paths.len(), "extracting ORB features");
    let descs = extract_all(&paths, &orb, "training ORB")?;
    let params = VocabularyParams {
        k: args.branching,
        levels: args.levels,
        seed: args.seed,
        ..VocabularyParams::default()
    };
    let voc = Vocabulary::build(&descs, params)?;
    voc.save(&args.out)
        .with_context(|| format!("saving vocabulary to {}", args.out.display()))?;
    println!(
        "vocabulary {}: {} images, {} words, written to {}",
        voc.model_id(),
        paths.len(),
        voc.n_words(),
        args.out.display()
    );
    Ok(())
}

/// Runs [`eval_vpr`] and prints the recall.
pub fn run_eval_vpr(args: &EvalVprArgs) -> anyhow::Result<()> {
    let voc = Vocabulary::load(&args.vocab)?;
    let orb = OrbParams {
        n_features: args.features,
        ..OrbParams::default()
    };
    let r = eval_vpr(&args.db, &args.query, &args.gt, &voc, &orb)?;
    println!("bovw {}: {r}", voc.model_id());
    Ok(())
}
