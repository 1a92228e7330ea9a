//! PCA-whitening of global descriptors: a fitted [`PcaWhitening`] (`D → d`, then L2) applied
//! after a backend, so an index holds `d`-dimensional descriptors instead of `D`-dimensional
//! ones (AnyLoc ViT-G VLAD: 49 152 → e.g. 512, 96× less memory in f32).
//!
//! The whitened model is a different model: its [`DescriptorModelId`] keeps the backend and
//! weights of the inner one and appends `+pca{fingerprint}` to the settings, with `dim = d`, so
//! whitened and raw descriptors (or two whitenings) are never compared.
//!
//! Files are written by `loopd vocab whiten` (little-endian, see [`PcaWhitening::to_bytes`]).

use std::path::Path;

use loopd_index::PcaWhitening;

use crate::descriptor::{DescriptorModelId, GlobalDescriptor};
use crate::error::{PlaceError, Result};

/// How to make a whitening file, for error messages.
pub const HOW_TO_FIT: &str = "fit one with `loopd vocab whiten --backend B --vocab V --images DIR... \
     --dim d --out FILE` on images that are not queried";

/// Reads a whitening file; errors name the file and say how to make one.
pub fn read_whitening(path: &Path) -> Result<PcaWhitening> {
    let bytes = std::fs::read(path).map_err(|e| PlaceError::BadFile {
        path: path.to_path_buf(),
        message: format!("cannot read the PCA-whitening file ({e}); {HOW_TO_FIT}"),
    })?;
    PcaWhitening::from_bytes(&bytes).map_err(|e| PlaceError::BadFile {
        path: path.to_path_buf(),
        message: format!("{e}; {HOW_TO_FIT}"),
    })
}

/// Reads a whitening file and checks that it takes `in_dim`-dimensional descriptors.
pub fn load_whitening(path: &Path, in_dim: usize) -> Result<PcaWhitening> {
    let pca = read_whitening(path)?;
    if pca.in_dim() != in_dim {
        return Err(PlaceError::BadFile {
            path: path.to_path_buf(),
            message: format!(
                "PCA-whitening takes {}-D descriptors but the backend makes {in_dim}-D ones \
                 (fitted for another backend or vocabulary); {HOW_TO_FIT}",
                pca.in_dim()
            ),
        });
    }
    Ok(pca)
}

/// The model id of `inner`'s descriptors after `pca`.
pub fn whitened_id(inner: &DescriptorModelId, pca: &PcaWhitening) -> DescriptorModelId {
    DescriptorModelId {
        backend: inner.backend.clone(),
        model: inner.model.clone(),
        weights_sha256: inner.weights_sha256.clone(),
        settings: format!("{}+pca{:016x}", inner.settings, pca.id()),
        dim: pca.out_dim(),
    }
}

/// A backend followed by PCA-whitening: `y = P (x − μ) / ‖P (x − μ)‖₂`.
pub struct Whitened {
    inner: Box<dyn GlobalDescriptor>,
    pca: PcaWhitening,
    id: DescriptorModelId,
}

impl Whitened {
    /// Wraps `inner`; errors if `pca` takes another dimension than `inner` makes.
    pub fn new(inner: Box<dyn GlobalDescriptor>, pca: PcaWhitening) -> Result<Self> {
        if pca.in_dim() != inner.model_id().dim {
            return Err(PlaceError::Config(format!(
                "PCA-whitening takes {}-D descriptors, the backend makes {}-D ones",
                pca.in_dim(),
                inner.model_id().dim
            )));
        }
        let id = whitened_id(inner.model_id(), &pca);
        Ok(Self { inner, pca, id })
    }

    /// The whitening.
    pub fn whitening(&self) -> &PcaWhitening {
        &self.pca
    }
}

impl GlobalDescriptor for Whitened {
    fn model_id(&self) -> &DescriptorModelId {
        &self.id
    }

    fn describe(&self, image: &image::DynamicImage) -> Result<Vec<f32>> {
        let x = self.inner.describe(image)?;
        self.pca
            .apply(&x)
            .map_err(|e| PlaceError::Input(format!("PCA-whitening: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loopd_index::WhiteningConfig;
    use rand::{Rng, SeedableRng};

    /// A backend that returns the image's mean RGB, spread over 8 fixed unit directions.
    struct MeanColour(DescriptorModelId);

    impl GlobalDescriptor for MeanColour {
        fn model_id(&self) -> &DescriptorModelId {
            &self.0
        }
        fn describe(&self, image: &image::DynamicImage) -> Result<Vec<f32>> {
            let rgb = image.to_rgb8();
            let n = (rgb.width() * rgb.height()) as f32;
            let mut m = [0f32; 3];
            for p in rgb.pixels() {
                for c in 0..3 {
                    m[c] += p[c] as f32 / 255.0 / n;
                }
            }
            let mut v: Vec<f32> = (0..8)
                .map(|j| m[j % 3] * (j as f32 + 1.0) - m[(j + 1) % 3] + 0.1)
                .collect();
            crate::vlad::l2_normalize(&mut v);
            Ok(v)
        }
    }

    fn backend() -> MeanColour {
        MeanColour(DescriptorModelId {
            backend: "test".into(),
            model: "mean-colour".into(),
            weights_sha256: "00".repeat(32),
            settings: "{}".into(),
            dim: 8,
        })
    }

    fn image(rgb: [u8; 3]) -> image::DynamicImage {
        image::DynamicImage::ImageRgb8(image::RgbImage::from_pixel(4, 3, image::Rgb(rgb)))
    }

    #[test]
    fn whitened_descriptors_are_the_pca_of_the_backends_and_a_model_of_their_own() {
        let inner = backend();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let train: Vec<f32> = (0..40)
            .flat_map(|_| {
                let img = image([rng.random(), rng.random(), rng.random()]);
                inner.describe(&img).unwrap()
            })
            .collect();
        let pca = PcaWhitening::fit(&train, 8, WhiteningConfig::new(3)).unwrap();
        let img = image([200, 30, 90]);
        let raw = inner.describe(&img).unwrap();
        let w = Whitened::new(Box::new(backend()), pca.clone()).unwrap();
        let got = w.describe(&img).unwrap();
        // Independent: y = P (x − μ), normalised, from the model's mean and projection.
        let mut want: Vec<f32> = (0..3)
            .map(|j| {
                (0..8)
                    .map(|i| pca.projection()[j * 8 + i] * (raw[i] - pca.mean()[i]))
                    .sum()
            })
            .collect();
        crate::vlad::l2_normalize(&mut want);
        assert_eq!(got.len(), 3);
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-5, "{got:?} vs {want:?}");
        }
        let id = w.model_id();
        assert_eq!(id.dim, 3);
        assert_eq!(id.backend, "test");
        assert_ne!(id.fingerprint(), inner.model_id().fingerprint());
        assert!(id.ensure_same(inner.model_id()).is_err());
        // Another whitening is another model.
        let other = PcaWhitening::fit(&train[..8 * 30], 8, WhiteningConfig::new(3)).unwrap();
        assert_ne!(whitened_id(inner.model_id(), &other), *id);
    }

    #[test]
    fn whitening_files_of_another_dimension_or_garbage_are_refused_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("loopd-whiten-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let train: Vec<f32> = (0..20 * 8).map(|_| rng.random::<f32>()).collect();
        let pca = PcaWhitening::fit(&train, 8, WhiteningConfig::new(4)).unwrap();
        let good = dir.join("pca.bin");
        std::fs::write(&good, pca.to_bytes()).unwrap();
        assert_eq!(load_whitening(&good, 8).unwrap(), pca);
        let err = load_whitening(&good, 16).unwrap_err().to_string();
        assert!(err.contains("pca.bin") && err.contains("16-D"), "{err}");
        let bad = dir.join("garbage.bin");
        std::fs::write(&bad, b"not a whitening file at all").unwrap();
        let err = load_whitening(&bad, 8).unwrap_err().to_string();
        assert!(
            err.contains("garbage.bin") && err.contains("loopd vocab whiten"),
            "{err}"
        );
        let err = load_whitening(&dir.join("missing.bin"), 8)
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.bin"), "{err}");
        assert!(
            Whitened::new(
                Box::new(backend()),
                PcaWhitening::fit(&train[..80], 4, WhiteningConfig::new(2)).unwrap()
            )
            .is_err()
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
