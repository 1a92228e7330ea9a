//! AnyLoc-VLAD-DINOv2 (Keetha et al., `AnyLoc/AnyLoc: demo/`): DINOv2 facets of one block,
//! CLS (and registers) dropped, each patch L2-normalised, aggregated with hard cosine VLAD.
//!
//! Defaults are AnyLoc's: ViT-G/14, block 31 (0-based), value facet, 32 clusters, the demo's
//! resize rule (long side ≤ 1024). For S/B/L see [`DinoV2Arch::anyloc_default_layer`].

pub mod preprocess;

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::descriptor::{DescriptorModelId, GlobalDescriptor, sha256_files};
use crate::dinov2::{DinoV2, DinoV2Arch, Facet, PosEmbedInterpolation};
use crate::error::{PlaceError, Result};
use crate::vlad::{Vlad, l2_normalize};
use crate::vocab::Vocabulary;
use crate::weights::HostTensor;
pub use preprocess::{Normalised, ResizeRule, preprocess_image, preprocess_rgb};

/// Settings that change AnyLoc's output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AnyLocSettings {
    /// Block whose facet is used (0-based).
    pub layer: usize,
    /// Facet of that block.
    pub facet: Facet,
    /// Image resize rule.
    pub resize: ResizeRule,
    /// Positional-embedding interpolation.
    pub interpolation: PosEmbedInterpolation,
}

impl AnyLocSettings {
    /// AnyLoc's defaults for an architecture (value facet, demo resize).
    pub fn for_arch(arch: DinoV2Arch) -> Self {
        Self {
            layer: arch.anyloc_default_layer(),
            facet: Facet::Value,
            resize: ResizeRule::default(),
            interpolation: PosEmbedInterpolation::OfficialOffset,
        }
    }
}

/// The architecture matching a loaded model's width (if it is a released size).
pub fn arch_of(model: &DinoV2) -> Option<DinoV2Arch> {
    match model.config().embed_dim {
        384 => Some(DinoV2Arch::Small),
        768 => Some(DinoV2Arch::Base),
        1024 => Some(DinoV2Arch::Large),
        1536 => Some(DinoV2Arch::Giant),
        _ => None,
    }
}

/// Per-patch facet extraction (the part of AnyLoc before VLAD).
pub struct FacetExtractor {
    model: DinoV2,
    settings: AnyLocSettings,
}

impl FacetExtractor {
    /// Wraps a model; checks the layer exists.
    pub fn new(mut model: DinoV2, settings: AnyLocSettings) -> Result<Self> {
        if settings.layer >= model.config().depth {
            return Err(PlaceError::Config(format!(
                "AnyLoc layer {} does not exist in a {}-block model",
                settings.layer,
                model.config().depth
            )));
        }
        model.set_interpolation(settings.interpolation);
        Ok(Self { model, settings })
    }

    /// Loads DINOv2 weights (either layout) on `device`; `settings = None` picks AnyLoc's
    /// defaults for the detected size.
    pub fn load(weights: &Path, settings: Option<AnyLocSettings>, device: &Device) -> Result<Self> {
        let model = DinoV2::load(weights, None, device)?;
        let settings = match settings {
            Some(s) => s,
            None => AnyLocSettings::for_arch(arch_of(&model).ok_or_else(|| {
                PlaceError::Config("not a released DINOv2 size: give the layer explicitly".into())
            })?),
        };
        Self::new(model, settings)
    }

    /// The model.
    pub fn model(&self) -> &DinoV2 {
        &self.model
    }

    /// The settings.
    pub fn settings(&self) -> &AnyLocSettings {
        &self.settings
    }

    /// Facet of every patch of a preprocessed image, each row L2-normalised: `[N, C]`.
    pub fn patch_descriptors(&self, img: &Normalised) -> Result<HostTensor> {
        let device = self.model.device();
        let pixels: Tensor<4> = Tensor::from_data(
            TensorData::new(img.chw.clone(), [1, 3, img.height, img.width]),
            device,
        );
        let x = self
            .model
            .patch_facet(pixels, self.settings.layer, self.settings.facet)?;
        let [_, n, c] = x.dims();
        let mut data = x
            .try_into_vec_as::<f32>()
            .map_err(|e| PlaceError::Backend(format!("{e:?}")))?;
        data.chunks_exact_mut(c).for_each(l2_normalize);
        HostTensor::new(vec![n, c], data)
    }

    /// Preprocesses and extracts an image's normalised patch descriptors.
    pub fn describe_patches(&self, image: &image::DynamicImage) -> Result<HostTensor> {
        let p = self.model.config().patch_size;
        self.patch_descriptors(&preprocess_image(image, self.settings.resize, p)?)
    }

    /// Model name, e.g. `dinov2_vitg14` or `dinov2_vits14_reg4`.
    pub fn model_name(&self) -> String {
        let reg = if self.model.config().num_register_tokens > 0 {
            "_reg4"
        } else {
            ""
        };
        match arch_of(&self.model) {
            Some(a) => format!("dinov2_{}{reg}", a.short_name()),
            None => format!("dinov2_custom{}{reg}", self.model.config().embed_dim),
        }
    }

    /// The `descriptor` metadata string of vocabularies trained on these patches.
    pub fn vocabulary_tag(&self) -> String {
        format!(
            "{}/l{}/{}",
            self.model_name(),
            self.settings.layer,
            self.settings.facet.name()
        )
    }
}

/// AnyLoc-VLAD-DINOv2.
pub struct AnyLoc {
    extractor: FacetExtractor,
    vlad: Vlad,
    id: DescriptorModelId,
}

impl AnyLoc {
    /// Combines an extractor with a vocabulary; `weights_sha256` identifies both files.
    pub fn new(
        extractor: FacetExtractor,
        vocab: &Vocabulary,
        weights_sha256: String,
    ) -> Result<Self> {
        let c = extractor.model().config().embed_dim;
        if vocab.dim() != c {
            return Err(PlaceError::Config(format!(
                "vocabulary centres are {}-D but the facet is {c}-D",
                vocab.dim()
            )));
        }
        if let Some(tag) = vocab.descriptor()
            && tag != extractor.vocabulary_tag()
        {
            tracing::warn!(vocab = tag, model = %extractor.vocabulary_tag(), "vocabulary was trained on another facet");
        }
        let vlad = Vlad::new(&vocab.centres)?;
        let settings = serde_json::json!({
            "settings": extractor.settings(),
            "clusters": vlad.clusters(),
            "vlad": "hard-cosine-intranorm",
        })
        .to_string();
        let id = DescriptorModelId {
            backend: "anyloc".into(),
            model: extractor.model_name(),
            weights_sha256,
            settings,
            dim: vlad.output_dim(),
        };
        Ok(Self {
            extractor,
            vlad,
            id,
        })
    }

    /// Loads DINOv2 weights and a vocabulary (`c_centers.pt` or loopd safetensors).
    pub fn load(
        weights: &Path,
        vocab: &Path,
        settings: Option<AnyLocSettings>,
        device: &Device,
    ) -> Result<Self> {
        let extractor = FacetExtractor::load(weights, settings, device)?;
        let vocabulary = Vocabulary::load(vocab, None)?;
        let sha = sha256_files(&[weights, vocab])?;
        Self::new(extractor, &vocabulary, sha)
    }

    /// The facet extractor.
    pub fn extractor(&self) -> &FacetExtractor {
        &self.extractor
    }

    /// VLAD of a preprocessed image.
    pub fn describe_normalised(&self, img: &Normalised) -> Result<Vec<f32>> {
        let patches = self.extractor.patch_descriptors(img)?;
        self.vlad.aggregate(&patches.data)
    }
}

impl GlobalDescriptor for AnyLoc {
    fn model_id(&self) -> &DescriptorModelId {
        &self.id
    }

    fn describe(&self, image: &image::DynamicImage) -> Result<Vec<f32>> {
        let patches = self.extractor.describe_patches(image)?;
        self.vlad.aggregate(&patches.data)
    }
}
