//! Loading the networks and vocabularies the pipeline needs, with errors that say what to do.

use std::path::{Path, PathBuf};

use loopd_features::{
    DetectorConfig, Extractor, FeatureKind, LightGlue, LightGlueConfig, ModelsDir,
};
use loopd_place::cli::{BackendArgs, BackendKind};

use super::place::{PlaceModel, bovw_model};
use crate::config::{Backend, PipelineConfig};
use crate::error::{Error, Result};

/// Everything the workers run.
pub struct Models {
    /// Global descriptor for retrieval.
    pub place: PlaceModel,
    /// Which local features verification uses.
    pub features: FeatureKind,
    /// DISK or XFeat.
    pub extractor: Extractor,
    /// Its settings (DISK, DPV-SLAM's: 2048 keypoints, window 15, threshold 40).
    pub detector: DetectorConfig,
    /// LightGlue or LighterGlue.
    pub glue: LightGlue,
    /// Its settings.
    pub glue_config: LightGlueConfig,
    /// Id of the cached local features (network, weights and settings).
    pub local_model_id: String,
}

impl Models {
    /// Id of what describing a keyframe makes: the place model's, and with XFeat features
    /// under a backend that does not aggregate them (anyloc, bovw) the local features' too, so
    /// switching `[pipeline] features` re-describes stored keyframes (DISK ids are as before).
    pub fn described_id(&self) -> String {
        let place = self.place.model_id();
        if self.features == FeatureKind::Disk || self.place.aggregated_features().is_some() {
            place
        } else {
            format!("{place}+{}", self.local_model_id)
        }
    }
}

/// Environment variable naming the folder of default vocabulary files (`~/.cache/loopd/vocab`
/// when unset; the container image sets `/usr/share/loopd/vocab`).
pub const VOCAB_DIR_ENV: &str = "LOOPD_VOCAB_DIR";

fn home_cache(file: &str) -> PathBuf {
    std::env::var_os(VOCAB_DIR_ENV)
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            std::env::var_os("HOME")
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from("."))
                .join(".cache/loopd/vocab")
        })
        .join(file)
}

fn opt_path(s: &str) -> Option<PathBuf> {
    (!s.is_empty()).then(|| PathBuf::from(s))
}

/// The vocabulary file of a backend: the configured one, else the default path.
pub fn vocabulary_path(config: &PipelineConfig, backend: Backend) -> PathBuf {
    opt_path(&config.vocabulary).unwrap_or_else(|| {
        home_cache(match backend {
            Backend::Anyloc => "anyloc.safetensors",
            Backend::DiskVlad => "disk-vlad.safetensors",
            Backend::XfeatVlad => "xfeat-vlad.safetensors",
            Backend::Bovw | Backend::None | Backend::Auto => "bovw.bin",
        })
    })
}

/// Resolves `auto` to the first backend whose files exist, or `none`.
pub fn resolve_backend(config: &PipelineConfig) -> Backend {
    if config.backend != Backend::Auto {
        return config.backend;
    }
    let models = ModelsDir::resolve(opt_path(&config.models_dir).as_deref());
    let has = |f: loopd_features::weights::WeightsFile| models.path().join(f.file_name).is_file();
    let disk_ok = has(loopd_features::weights::DISK_DEPTH);
    let xfeat_ok = has(loopd_features::weights::XFEAT);
    let dinov2 = opt_path(&config.dinov2_weights);
    if dinov2.as_ref().is_some_and(|p| p.is_file())
        && vocabulary_path(config, Backend::Anyloc).is_file()
    {
        return Backend::Anyloc;
    }
    // VLAD over the configured local features (DISK unless features = "xfeat").
    let (vlad_ok, vlad) = match config.features {
        crate::config::Features::Xfeat => (xfeat_ok, Backend::XfeatVlad),
        _ => (disk_ok, Backend::DiskVlad),
    };
    if vlad_ok && vocabulary_path(config, vlad).is_file() {
        return vlad;
    }
    if disk_ok && vocabulary_path(config, Backend::Bovw).is_file() {
        return Backend::Bovw;
    }
    Backend::None
}

fn need(path: &Path, what: &str, how: &str) -> Result<()> {
    if path.is_file() {
        Ok(())
    } else {
        Err(Error::FailedPrecondition(format!(
            "{what} not found at {}: {how}",
            path.display()
        )))
    }
}

/// The place model of `backend` from its vocabulary (and, for anyloc, the DINOv2 weights); a
/// disk-vlad model's id is completed once DISK is loaded.
fn place_model(
    config: &PipelineConfig,
    backend: Backend,
    models_dir: &Option<PathBuf>,
) -> Result<PlaceModel> {
    let vocab = vocabulary_path(config, backend);
    Ok(match backend {
        Backend::Bovw => {
            need(
                &vocab,
                "bovw vocabulary",
                "build one with `loopd vocab build --kind bovw --images DIR --out FILE` and set [pipeline] vocabulary",
            )?;
            bovw_model(&vocab, config.bovw_features)?
        }
        Backend::DiskVlad | Backend::XfeatVlad => {
            let features = backend
                .vlad_features()
                .expect("disk-vlad and xfeat-vlad aggregate local features");
            let (name, kind, dim) = (backend, features.weights()[0].0, features.descriptor_dim());
            need(
                &vocab,
                &format!("{name} vocabulary"),
                &format!(
                    "build one with `loopd vocab build --backend {name} --images DIR --out FILE` and set [pipeline] vocabulary"
                ),
            )?;
            let bad = |e: &dyn std::fmt::Display| {
                Error::FailedPrecondition(format!("{name} vocabulary {}: {e}", vocab.display()))
            };
            let v = loopd_place::vocab::Vocabulary::load(&vocab, None).map_err(|e| bad(&e))?;
            let vlad = loopd_place::vlad::Vlad::new(&v.centres).map_err(|e| bad(&e))?;
            if vlad.dim() != dim {
                return Err(Error::FailedPrecondition(format!(
                    "{name} vocabulary {} has {}-D centres; {kind} descriptors are {dim}-D \
                     (build it with `loopd vocab build --backend {name}`)",
                    vocab.display(),
                    vlad.dim(),
                )));
            }
            let sha = loopd_place::descriptor::sha256_files(&[vocab.as_path()])
                .map_err(|e| Error::FailedPrecondition(e.to_string()))?;
            PlaceModel::DiskVlad {
                features,
                vlad: Box::new(vlad),
                // Completed below once DISK is loaded (its weights and settings are part of it).
                id: sha,
            }
        }
        Backend::Anyloc => {
            need(
                &vocab,
                "anyloc vocabulary",
                "build one with `loopd vocab build --backend anyloc --images DIR --out FILE`, or use an AnyLoc \
                 c_centers.pt, and set [pipeline] vocabulary",
            )?;
            let Some(dinov2) = opt_path(&config.dinov2_weights) else {
                return Err(Error::FailedPrecondition(
                    "anyloc needs DINOv2 weights: set [pipeline] dinov2_weights or LOOPD_DINOV2_WEIGHTS \
                     (download https://dl.fbaipublicfiles.com/dinov2/dinov2_vitg14/dinov2_vitg14_pretrain.pth)"
                        .into(),
                ));
            };
            need(
                &dinov2,
                "DINOv2 weights",
                "download https://dl.fbaipublicfiles.com/dinov2/dinov2_vitg14/dinov2_vitg14_pretrain.pth",
            )?;
            let args = BackendArgs {
                backend: BackendKind::Anyloc,
                dinov2: Some(dinov2),
                dinov2_heads: None,
                vocab: Some(vocab.clone()),
                layer: None,
                facet: "value".into(),
                resize: config.anyloc_resize.clone(),
                interpolation: "official".into(),
                models_dir: models_dir.clone(),
                disk_keypoints: 2048,
                disk_max_side: 640,
                device: config.device.as_str().to_string(),
                // The pipeline whitens every dense model alike, below.
                whitening: Vec::new(),
            };
            PlaceModel::Dense(
                args.build()
                    .map_err(|e| Error::FailedPrecondition(format!("anyloc: {e:#}")))?,
            )
        }
        Backend::None | Backend::Auto => {
            return Err(Error::Internal(format!(
                "models::load called for backend `{backend}`: resolve it first (resolve_backend)"
            )));
        }
    })
}

/// Loads the models of `backend` (not `none`/`auto`).
pub fn load(config: &PipelineConfig, backend: Backend) -> Result<Models> {
    let models_dir = opt_path(&config.models_dir);
    let dir = ModelsDir::resolve(models_dir.as_deref());
    let fetch = "run tools/fetch-models.sh (or set [pipeline] models_dir / LOOPD_MODELS_DIR)";
    config
        .check_features(backend)
        .map_err(Error::FailedPrecondition)?;
    let features = config.local_features(backend);
    let [network, matcher] = features.weights();
    for (what, file) in [network, matcher] {
        need(
            &dir.path().join(file.file_name),
            &format!("{what} weights"),
            fetch,
        )?;
    }
    let device = loopd_place::device::device_from_name(config.device.as_str())
        .map_err(|e| Error::FailedPrecondition(format!("[pipeline] device: {e}")))?;
    let place = place_model(config, backend, &models_dir)?;
    let extractor = Extractor::from_models_dir(features, &dir, &device)
        .map_err(|e| Error::FailedPrecondition(format!("{}: {e}", network.0)))?;
    let glue = features
        .matcher(&dir, &device)
        .map_err(|e| Error::FailedPrecondition(format!("{}: {e}", matcher.0)))?;
    let v = config.detector_params(features);
    let detector = v.detector();
    // Features are stored in undistorted full-resolution pixels ("-u"), from images scaled to
    // `max_side` ("-sN") when set.
    let short = extractor.model_id(&detector).short();
    let local_model_id = if v.max_side > 0 {
        format!("{short}-s{}-u", v.max_side)
    } else {
        format!("{short}-u")
    };
    let place = match place {
        PlaceModel::DiskVlad { features, vlad, id } => PlaceModel::DiskVlad {
            features,
            id: format!(
                "{}:{}:k{}:vocab{}",
                backend,
                local_model_id,
                vlad.clusters(),
                &id[..16]
            ),
            vlad,
        },
        other => other,
    };
    let place = match opt_path(&config.whitening) {
        None => place,
        Some(path) => {
            let pca = loopd_place::whiten::read_whitening(&path)
                .map_err(|e| Error::FailedPrecondition(format!("[pipeline] whitening {e}")))?;
            place.whitened(pca).map_err(|e| match e {
                Error::FailedPrecondition(m) => {
                    Error::FailedPrecondition(format!("{m} ({})", path.display()))
                }
                other => other,
            })?
        }
    };
    Ok(Models {
        place,
        features,
        extractor,
        detector,
        glue,
        glue_config: features.matcher_defaults(),
        local_model_id,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A 4-centre disk-vlad vocabulary (512-D descriptors) and the default pipeline config
    /// that uses it, with `whitening` set to `whitening`.
    fn config(dir: &Path, whitening: &Path) -> PipelineConfig {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let centres: Vec<f32> = (0..4 * 128).map(|_| rng.random::<f32>() - 0.5).collect();
        let vocab = dir.join("vocab.safetensors");
        loopd_place::vocab::Vocabulary {
            centres: loopd_place::weights::HostTensor::new(vec![4, 128], centres).unwrap(),
            metadata: Default::default(),
        }
        .save(&vocab)
        .unwrap();
        let mut c = crate::config::Config::defaults().unwrap().pipeline;
        c.backend = Backend::DiskVlad;
        c.vocabulary = vocab.display().to_string();
        c.whitening = whitening.display().to_string();
        c
    }

    fn pca(in_dim: usize, out_dim: usize) -> loopd_index::PcaWhitening {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let n = out_dim + 10;
        let x: Vec<f32> = (0..n * in_dim).map(|_| rng.random::<f32>()).collect();
        loopd_index::PcaWhitening::fit(&x, in_dim, loopd_index::WhiteningConfig::new(out_dim))
            .unwrap()
    }

    fn load_error(c: &PipelineConfig) -> String {
        match load(c, Backend::DiskVlad) {
            Ok(_) => panic!("loaded"),
            Err(e) => e.to_string(),
        }
    }

    /// Needs the DISK and LightGlue weights (tools/fetch-models.sh), as the server does.
    #[test]
    fn a_whitening_file_that_is_missing_corrupt_or_of_another_dimension_stops_the_load_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing-pca.bin");
        let err = load_error(&config(dir.path(), &missing));
        assert!(
            err.contains("missing-pca.bin") && err.contains("loopd vocab whiten"),
            "{err}"
        );
        let corrupt = dir.path().join("corrupt-pca.bin");
        std::fs::write(&corrupt, &pca(512, 8).to_bytes()[..100]).unwrap();
        let err = load_error(&config(dir.path(), &corrupt));
        assert!(err.contains("corrupt-pca.bin"), "{err}");
        let other = dir.path().join("other-pca.bin");
        std::fs::write(&other, pca(256, 8).to_bytes()).unwrap();
        let err = load_error(&config(dir.path(), &other));
        assert!(
            err.contains("other-pca.bin") && err.contains("256-D") && err.contains("512-D"),
            "{err}"
        );
        let good = dir.path().join("pca.bin");
        std::fs::write(&good, pca(512, 8).to_bytes()).unwrap();
        let m = load(&config(dir.path(), &good), Backend::DiskVlad).expect("loads");
        assert!(
            m.place.model_id().ends_with("-d8"),
            "{}",
            m.place.model_id()
        );
        assert_eq!(m.place.backend(), "disk-vlad");
    }
}
