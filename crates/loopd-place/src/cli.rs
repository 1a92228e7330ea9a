//! `loopd describe`, `loopd vocab build`, `loopd eval vpr` (clap types and their `run`
//! functions; the `loopd` binary wires them in).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::anyloc::{AnyLoc, AnyLocSettings, FacetExtractor, ResizeRule, arch_of};
use crate::descriptor::GlobalDescriptor;
use crate::device::device_from_name;
use crate::dinov2::{Facet, PosEmbedInterpolation};
use crate::disk_vlad::{DiskLocal, DiskVlad, DiskVladSettings};
use crate::eval::{GroundTruth, list_images, recall_at_k, recall_at_k_indexed};
use crate::kmeans::{KMeansConfig, kmeans_cosine};
use crate::vlad::l2_normalize;
use crate::vocab::Vocabulary;
use crate::weights::HostTensor;
use crate::whiten::{Whitened, load_whitening};

/// Global descriptor backends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendKind {
    /// AnyLoc-VLAD-DINOv2 (needs DINOv2 weights and a vocabulary).
    Anyloc,
    /// VLAD over DISK descriptors.
    DiskVlad,
    /// VLAD over XFeat descriptors.
    XfeatVlad,
    /// ORB bag of words (loopd-bovw).
    Bovw,
}

/// Options shared by every command that builds a descriptor backend.
#[derive(Debug, Clone, clap::Args)]
pub struct BackendArgs {
    /// Descriptor backend.
    #[arg(long, value_enum, default_value = "anyloc")]
    pub backend: BackendKind,
    /// DINOv2 weights: official `dinov2_vit*14[_reg4]_pretrain.pth` or HF `model.safetensors`.
    #[arg(long, env = "LOOPD_DINOV2_WEIGHTS")]
    pub dinov2: Option<PathBuf>,
    /// Attention heads of the DINOv2 model (default: width / 64, true of released models).
    #[arg(long)]
    pub dinov2_heads: Option<usize>,
    /// VLAD vocabulary (loopd safetensors or AnyLoc `c_centers.pt`).
    #[arg(long)]
    pub vocab: Option<PathBuf>,
    /// DINOv2 block (0-based); default AnyLoc's per size (G: 31, L: 18, S/B: 9).
    #[arg(long)]
    pub layer: Option<usize>,
    /// DINOv2 facet: query, key, value, token.
    #[arg(long, default_value = "value")]
    pub facet: String,
    /// Resize rule: `long-side:N` (AnyLoc demo, N = 1024), `HxW` (benchmarks: 480x640), `none`.
    #[arg(long, default_value = "long-side:1024")]
    pub resize: String,
    /// Positional-embedding interpolation: `official` (+0.1 offset) or `size` (transformers).
    #[arg(long, default_value = "official")]
    pub interpolation: String,
    /// Folder with the DISK weights (default `$LOOPD_MODELS_DIR` or `~/.cache/loopd/models`).
    #[arg(long)]
    pub models_dir: Option<PathBuf>,
    /// Keypoints per image for disk-vlad / xfeat-vlad.
    #[arg(long, default_value_t = 2048)]
    pub disk_keypoints: usize,
    /// Downscale images so the long side is at most this before DISK / XFeat (0 = full size).
    #[arg(long, default_value_t = 640)]
    pub disk_max_side: u32,
    /// Device: `cpu` or `wgpu` (with the `wgpu` feature).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// PCA-whitening applied to every descriptor (a file from `loopd vocab whiten`).
    /// `loopd eval vpr` takes several and reports each beside the raw descriptors.
    #[arg(long, num_args = 1..)]
    pub whitening: Vec<PathBuf>,
}

/// Parses a resize rule (`long-side:1024`, `480x640`, `none`).
pub fn parse_resize(s: &str) -> anyhow::Result<ResizeRule> {
    if s == "none" {
        return Ok(ResizeRule::None);
    }
    if let Some(n) = s.strip_prefix("long-side:") {
        return Ok(ResizeRule::LongSide {
            max_side: n.parse().context("long-side:N needs an integer N")?,
        });
    }
    if let Some((h, w)) = s.split_once('x') {
        return Ok(ResizeRule::Fixed {
            height: h.parse().context("HxW needs integers")?,
            width: w.parse().context("HxW needs integers")?,
        });
    }
    bail!("unknown resize rule `{s}` (long-side:N, HxW or none)")
}

impl BackendArgs {
    fn anyloc_settings(
        &self,
        extractor_layer_default: Option<usize>,
    ) -> anyhow::Result<Option<AnyLocSettings>> {
        let interpolation = match self.interpolation.as_str() {
            "official" => PosEmbedInterpolation::OfficialOffset,
            "size" => PosEmbedInterpolation::Size,
            o => bail!("unknown interpolation `{o}` (official or size)"),
        };
        let Some(layer) = self.layer.or(extractor_layer_default) else {
            return Ok(None);
        };
        Ok(Some(AnyLocSettings {
            layer,
            facet: Facet::parse(&self.facet)?,
            resize: parse_resize(&self.resize)?,
            interpolation,
        }))
    }

    fn facet_extractor(
        &self,
        resize_override: Option<ResizeRule>,
    ) -> anyhow::Result<FacetExtractor> {
        let weights = self
            .dinov2
            .as_deref()
            .context("anyloc needs --dinov2 WEIGHTS (https://dl.fbaipublicfiles.com/dinov2/...)")?;
        let device = device_from_name(&self.device)?;
        let model = crate::dinov2::DinoV2::load(weights, self.dinov2_heads, &device)?;
        let default_layer = arch_of(&model).map(|a| a.anyloc_default_layer());
        let mut settings = self
            .anyloc_settings(default_layer)?
            .context("not a released DINOv2 size: pass --layer")?;
        if let Some(r) = resize_override {
            settings.resize = r;
        }
        Ok(FacetExtractor::new(model, settings)?)
    }

    fn disk_settings(&self) -> DiskVladSettings {
        let mut s = DiskVladSettings::of(match self.backend {
            BackendKind::XfeatVlad => loopd_features::FeatureKind::Xfeat,
            _ => loopd_features::FeatureKind::Disk,
        });
        s.disk.max_keypoints = Some(self.disk_keypoints);
        s.max_side = (self.disk_max_side > 0).then_some(self.disk_max_side);
        s
    }

    /// Builds the descriptor backend, whitened when `--whitening` is given.
    pub fn build(&self) -> anyhow::Result<Box<dyn GlobalDescriptor>> {
        let raw = self.build_raw()?;
        let path = match self.whitening.as_slice() {
            [] => return Ok(raw),
            [one] => one,
            _ => bail!(
                "one --whitening file per descriptor backend (only `eval vpr` compares several)"
            ),
        };
        let pca = load_whitening(path, raw.model_id().dim)?;
        Ok(Box::new(Whitened::new(raw, pca)?))
    }

    /// Builds the descriptor backend without `--whitening`.
    pub fn build_raw(&self) -> anyhow::Result<Box<dyn GlobalDescriptor>> {
        let vocab = || {
            self.vocab
                .as_deref()
                .context("--vocab VOCAB is required (loopd vocab build)")
        };
        match self.backend {
            BackendKind::Anyloc => {
                let extractor = self.facet_extractor(None)?;
                let vpath = vocab()?;
                let v = Vocabulary::load(vpath, None)?;
                let sha = crate::descriptor::sha256_files(&[
                    self.dinov2.as_deref().unwrap_or(vpath),
                    vpath,
                ])?;
                Ok(Box::new(AnyLoc::new(extractor, &v, sha)?))
            }
            BackendKind::DiskVlad | BackendKind::XfeatVlad => {
                let device = device_from_name(&self.device)?;
                Ok(Box::new(DiskVlad::load(
                    self.models_dir.as_deref(),
                    vocab()?,
                    self.disk_settings(),
                    &device,
                )?))
            }
            BackendKind::Bovw => bail!(
                "the bovw backend lives in loopd-bovw; its GlobalDescriptor adapter is not wired yet"
            ),
        }
    }
}

fn open_image(path: &Path) -> anyhow::Result<image::DynamicImage> {
    image::open(path).with_context(|| format!("decoding {}", path.display()))
}

fn progress(n: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(n as u64);
    if let Ok(style) = ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} [{elapsed}<{eta}]")
    {
        pb.set_style(style);
    }
    pb.set_message(what.to_string());
    pb
}

/// `loopd describe IMG`.
#[derive(Debug, Clone, clap::Args)]
pub struct DescribeArgs {
    /// Image file.
    pub image: PathBuf,
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Write `{model_id, descriptor}` as JSON here (else a summary is printed).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `loopd describe`.
pub fn run_describe(args: DescribeArgs) -> anyhow::Result<()> {
    let backend = args.backend.build()?;
    let img = open_image(&args.image)?;
    let t0 = std::time::Instant::now();
    let d = backend.describe(&img)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let id = backend.model_id();
    if let Some(out) = &args.out {
        let json =
            serde_json::json!({ "model_id": id, "fingerprint": id.fingerprint(), "descriptor": d });
        std::fs::write(out, serde_json::to_vec(&json)?)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    let norm: f32 = d.iter().map(|v| v * v).sum::<f32>().sqrt();
    println!(
        "{}: backend {} model {} dim {} norm {norm:.6} ({ms:.1} ms) fingerprint {}",
        args.image.display(),
        id.backend,
        id.model,
        d.len(),
        &id.fingerprint()[..16]
    );
    Ok(())
}

/// Kind of vocabulary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VocabKind {
    /// VLAD centres by cosine k-means.
    Vlad,
    /// Hierarchical bag-of-words (loopd-bovw).
    Bovw,
}

/// `loopd vocab ...`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum VocabCommand {
    /// Trains a vocabulary on the local descriptors of image folders.
    Build(VocabBuildArgs),
    /// Fits a PCA-whitening of a backend's global descriptors on image folders.
    Whiten(VocabWhitenArgs),
}

/// `loopd vocab whiten`.
#[derive(Debug, Clone, clap::Args)]
pub struct VocabWhitenArgs {
    /// Image folders (all their jpg/png files): use images that will not be queried.
    #[arg(long, num_args = 1.., required = true)]
    pub images: Vec<PathBuf>,
    /// Use every n-th image of each folder.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Output dimension d (at most the number of training images − 1); a list fits one
    /// whitening per value from the same descriptors.
    #[arg(long, value_delimiter = ',', required = true)]
    pub dim: Vec<usize>,
    /// Eigenvalue regulariser ε / λ₁ (0: plain whitening; 1 weighs every kept component within
    /// √2 of the first, close to a plain PCA projection); a list fits one per value. Default 1:
    /// on Gardens Point disk-vlad it gave the best or a tied recall@1 at 6 of 8 (dimension,
    /// traversal) cases, and 0.001 lost up to 18 points at d = 192 (tools/bench-vpr-whitening.sh).
    #[arg(long, value_delimiter = ',', default_value = "1")]
    pub regularizer: Vec<f64>,
    /// Output file (loopd's binary PCA format). With several dims or regularisers each goes
    /// to `STEM-d{d}-r{regularizer}.EXT` beside it.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// Runs `loopd vocab whiten`: describes every training image with the raw backend, fits
/// [`loopd_index::PcaWhitening`] and writes it.
pub fn run_vocab_whiten(args: &VocabWhitenArgs) -> anyhow::Result<()> {
    if !args.backend.whitening.is_empty() {
        bail!("--whitening is the output of `loopd vocab whiten`, not an input: use --out");
    }
    let backend = args.backend.build_raw()?;
    let mut files = Vec::new();
    for dir in &args.images {
        files.extend(list_images(dir)?.into_iter().step_by(args.every.max(1)));
    }
    let dim = backend.model_id().dim;
    let max_dim = args.dim.iter().copied().max().unwrap_or(0);
    if files.len() <= max_dim {
        bail!(
            "--dim {max_dim} needs more than {max_dim} training images, found {} (add folders or lower --every)",
            files.len()
        );
    }
    let train: Vec<f32> = describe_files(backend.as_ref(), &files, "descriptors")?
        .into_iter()
        .flatten()
        .collect();
    let several = args.dim.len() * args.regularizer.len() > 1;
    for &d in &args.dim {
        for &r in &args.regularizer {
            let mut cfg = loopd_index::WhiteningConfig::new(d);
            cfg.regularizer = r;
            let pca = loopd_index::PcaWhitening::fit(&train, dim, cfg)?;
            let out = if several {
                let stem = args
                    .out
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .unwrap_or("pca");
                let name = match args.out.extension().and_then(|e| e.to_str()) {
                    Some(ext) => format!("{stem}-d{d}-r{r}.{ext}"),
                    None => format!("{stem}-d{d}-r{r}"),
                };
                args.out.with_file_name(name)
            } else {
                args.out.clone()
            };
            std::fs::write(&out, pca.to_bytes())
                .with_context(|| format!("writing {}", out.display()))?;
            let ev = pca.eigenvalues();
            println!(
                "wrote {} ({dim} → {d} dimensions, regulariser {r}, from {} images of {}; eigenvalues {:.3e} … {:.3e}; id {:016x})",
                out.display(),
                files.len(),
                backend.model_id().backend,
                ev.first().copied().unwrap_or(0.0),
                ev.last().copied().unwrap_or(0.0),
                pca.id()
            );
        }
    }
    Ok(())
}

/// `loopd vocab build`.
#[derive(Debug, Clone, clap::Args)]
pub struct VocabBuildArgs {
    /// Image folders (all their jpg/png files).
    #[arg(long, num_args = 1.., required = true)]
    pub images: Vec<PathBuf>,
    /// Number of clusters K.
    #[arg(long, default_value_t = 32)]
    pub clusters: usize,
    /// Output safetensors file.
    #[arg(long)]
    pub out: PathBuf,
    /// Vocabulary kind.
    #[arg(long, value_enum, default_value = "vlad")]
    pub kind: VocabKind,
    /// Use every n-th image of each folder.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// k-means seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Branching factor k of a bovw vocabulary tree.
    #[arg(long, default_value_t = 10)]
    pub bovw_branching: usize,
    /// Depth L of a bovw vocabulary tree.
    #[arg(long, default_value_t = 5)]
    pub bovw_levels: usize,
    /// Resize for anyloc vocabulary images (AnyLoc: 320x320, cropped to 308x308).
    #[arg(long, default_value = "320x320")]
    pub vocab_resize: String,
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// Runs `loopd vocab ...`.
pub fn run_vocab(cmd: VocabCommand) -> anyhow::Result<()> {
    let args = match cmd {
        VocabCommand::Build(args) => args,
        VocabCommand::Whiten(args) => return run_vocab_whiten(&args),
    };
    if args.kind == VocabKind::Bovw {
        return loopd_bovw::cli::run_vocab_build(&loopd_bovw::cli::VocabBuildArgs {
            images: args.images,
            out: args.out,
            branching: args.bovw_branching,
            levels: args.bovw_levels,
            features: 500,
            stride: args.every,
            seed: args.seed,
        });
    }
    let mut files = Vec::new();
    for dir in &args.images {
        files.extend(list_images(dir)?.into_iter().step_by(args.every.max(1)));
    }
    type Extract = Box<dyn Fn(&image::DynamicImage) -> crate::Result<HostTensor>>;
    let (extract, tag): (Extract, String) = match args.backend.backend {
        BackendKind::Anyloc => {
            let ex = args
                .backend
                .facet_extractor(Some(parse_resize(&args.vocab_resize)?))?;
            let tag = ex.vocabulary_tag();
            (Box::new(move |img| ex.describe_patches(img)), tag)
        }
        BackendKind::DiskVlad | BackendKind::XfeatVlad => {
            let device = device_from_name(&args.backend.device)?;
            let local = DiskLocal::load(
                args.backend.models_dir.as_deref(),
                args.backend.disk_settings(),
                &device,
            )?;
            let tag = format!(
                "{}/{}",
                local.model_name(),
                serde_json::to_string(local.settings())?
            );
            (Box::new(move |img| local.descriptors(img)), tag)
        }
        BackendKind::Bovw => bail!("--backend bovw has no VLAD vocabulary; use --kind bovw"),
    };
    let pb = progress(files.len(), "descriptors");
    let mut data = Vec::new();
    let mut dim = 0;
    for f in &files {
        let d = extract(&open_image(f)?)?;
        dim = d.shape[1];
        data.extend(d.data);
        pb.inc(1);
    }
    pb.finish();
    data.chunks_exact_mut(dim.max(1)).for_each(l2_normalize);
    let n = data.len() / dim.max(1);
    tracing::info!(
        images = files.len(),
        descriptors = n,
        dim,
        "running cosine k-means"
    );
    let cfg = KMeansConfig {
        clusters: args.clusters,
        seed: args.seed,
        ..KMeansConfig::default()
    };
    let res = kmeans_cosine(&data, dim, &cfg)?;
    let mut metadata = std::collections::HashMap::new();
    metadata.insert("kind".to_string(), "vlad".to_string());
    metadata.insert("descriptor".to_string(), tag);
    metadata.insert("images".to_string(), files.len().to_string());
    metadata.insert("descriptors".to_string(), n.to_string());
    metadata.insert("kmeans".to_string(), serde_json::to_string(&cfg)?);
    metadata.insert("iterations".to_string(), res.iterations.to_string());
    let vocab = Vocabulary {
        centres: HostTensor::new(vec![args.clusters, dim], res.centres)?,
        metadata,
    };
    vocab.save(&args.out)?;
    println!(
        "wrote {} ({} clusters × {dim}, {n} descriptors from {} images, {} iterations)",
        args.out.display(),
        args.clusters,
        files.len(),
        res.iterations
    );
    Ok(())
}

/// `loopd eval vpr`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalVprArgs {
    /// Database image folder.
    #[arg(long)]
    pub db: PathBuf,
    /// Query image folder(s), each evaluated separately.
    #[arg(long, num_args = 1.., required = true)]
    pub query: Vec<PathBuf>,
    /// Ground truth CSV (`query_index,ref_indices`, VPR-Bench format).
    #[arg(long)]
    pub gt: PathBuf,
    /// Recall cut-offs.
    #[arg(long, value_delimiter = ',', default_value = "1,5,10")]
    pub ks: Vec<usize>,
    /// Rank through the server's descriptor index stored in this precision (`f32`, `f16`,
    /// `int8`; the `[pipeline] index_precision` setting) instead of exact f32 dot products: the
    /// recall that storage precision leaves.
    #[arg(long)]
    pub index_precision: Option<loopd_index::Precision>,
    #[command(flatten)]
    pub backend: BackendArgs,
}

fn describe_all(backend: &dyn GlobalDescriptor, dir: &Path) -> anyhow::Result<Vec<Vec<f32>>> {
    describe_files(backend, &list_images(dir)?, &dir.display().to_string())
}

/// Describes `files` in order, with a progress bar labelled `what`.
fn describe_files(
    backend: &dyn GlobalDescriptor,
    files: &[PathBuf],
    what: &str,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let pb = progress(files.len(), what);
    let mut out = Vec::with_capacity(files.len());
    for f in files {
        out.push(
            backend
                .describe(&open_image(f)?)
                .with_context(|| format!("describing {}", f.display()))?,
        );
        pb.inc(1);
    }
    pb.finish();
    Ok(out)
}

/// `x` whitened by `pca`, or `x` itself (borrowed) for the raw descriptors.
fn whiten<'a>(
    pca: &Option<loopd_index::PcaWhitening>,
    x: &'a [Vec<f32>],
) -> anyhow::Result<std::borrow::Cow<'a, [Vec<f32>]>> {
    Ok(match pca {
        None => std::borrow::Cow::Borrowed(x),
        Some(p) => std::borrow::Cow::Owned(x.iter().map(|v| p.apply(v)).collect::<Result<_, _>>()?),
    })
}

/// Runs `loopd eval vpr`, printing recall@k per query set.
pub fn run_eval_vpr(args: EvalVprArgs) -> anyhow::Result<()> {
    eval_vpr(&args).map(|_| ())
}

/// Evaluates and prints; returns recall@k (in `args.ks` order) per query folder, raw first and
/// then once per `--whitening` file.
pub fn eval_vpr(args: &EvalVprArgs) -> anyhow::Result<Vec<(PathBuf, Vec<f64>)>> {
    if args.backend.backend == BackendKind::Bovw {
        if !args.backend.whitening.is_empty() {
            bail!("--whitening applies to dense descriptors (anyloc, disk-vlad), not to bovw");
        }
        // Bag-of-words vectors are sparse and scored by DBoW2's L1 score, so they are evaluated
        // by loopd-bovw's inverted-file database rather than the dense VLAD path.
        let vocab =
            args.backend.vocab.clone().context(
                "--backend bovw needs --vocab FILE (from `loopd vocab build --kind bovw`)",
            )?;
        for q in &args.query {
            loopd_bovw::cli::run_eval_vpr(&loopd_bovw::cli::EvalVprArgs {
                db: args.db.clone(),
                query: q.clone(),
                gt: args.gt.clone(),
                vocab: vocab.clone(),
                features: 500,
            })?;
        }
        return Ok(Vec::new());
    }
    // Describe once with the raw backend; each whitening is applied to the same descriptors.
    let backend = args.backend.build_raw()?;
    let raw_dim = backend.model_id().dim;
    let mut variants: Vec<(String, Option<loopd_index::PcaWhitening>)> = vec![("raw".into(), None)];
    for path in &args.backend.whitening {
        variants.push((
            path.display().to_string(),
            Some(load_whitening(path, raw_dim)?),
        ));
    }
    let mut table = Vec::new();
    let db = describe_all(backend.as_ref(), &args.db)?;
    let gt = GroundTruth::load(&args.gt, db.len())?;
    println!(
        "backend {} ({}), database {} ({} images)",
        backend.model_id().backend,
        backend.model_id().model,
        args.db.display(),
        db.len()
    );
    // Each variant's database, whitened once for every query folder.
    let dbs = variants
        .iter()
        .map(|(_, pca)| whiten(pca, &db))
        .collect::<anyhow::Result<Vec<_>>>()?;
    for q in &args.query {
        let queries = describe_all(backend.as_ref(), q)?;
        for ((label, pca), db) in variants.iter().zip(&dbs) {
            let queries = whiten(pca, &queries)?;
            let (recalls, n) = match args.index_precision {
                None => recall_at_k(db, &queries, &gt, &args.ks)?,
                Some(p) => recall_at_k_indexed(db, &queries, &gt, &args.ks, p)?,
            };
            let cells: Vec<String> = args
                .ks
                .iter()
                .zip(&recalls)
                .map(|(k, r)| format!("R@{k} {:.1}%", r * 100.0))
                .collect();
            let dim = pca.as_ref().map_or(raw_dim, |p| p.out_dim());
            let descriptors = if variants.len() > 1 {
                format!(" [{label}: {dim}-D]")
            } else {
                String::new()
            };
            println!(
                "query {} ({n} queries){descriptors}: {}",
                q.display(),
                cells.join("  ")
            );
            table.push((q.clone(), recalls));
        }
    }
    Ok(table)
}
