//! Place recognition for the pipeline: one interface over the dense global descriptors of
//! `loopd-place` (AnyLoc, disk-vlad; cosine similarity, exact search in `loopd-index`) and the
//! sparse bag of words of `loopd-bovw` (DBoW2's L1 score over an inverted file).
//!
//! Every stored descriptor carries the model id (a fingerprint of backend, weights, vocabulary
//! and settings); descriptors of another model are ignored when an index is built, so changing
//! the backend never mixes incomparable scores.

mod descriptor;
mod index;

use loopd_bovw::{BowDatabase, GrayImage, OrbExtractor, OrbParams, Vocabulary};
use loopd_index::{DescriptorSettings, FlatIndex, Precision};
use loopd_place::GlobalDescriptor;

use crate::error::{Error, Result};

pub use descriptor::PlaceDescriptor;
pub use index::{PlaceIndex, PlaceKey, PlaceMatch};

/// A descriptor model: what turns an image into a [`PlaceDescriptor`].
pub enum PlaceModel {
    /// AnyLoc (a full network of its own).
    Dense(Box<dyn GlobalDescriptor>),
    /// disk-vlad (or xfeat-vlad) over the keyframe's verification features (one DISK or XFeat
    /// run per keyframe serves both retrieval and verification): hard cosine VLAD,
    /// intra-normalised, L2.
    DiskVlad {
        /// Whose descriptors it aggregates.
        features: loopd_features::FeatureKind,
        /// The VLAD aggregator (vocabulary centres).
        vlad: Box<loopd_place::vlad::Vlad>,
        /// Model id: DISK weights and settings, vocabulary hash.
        id: String,
    },
    /// ORB + vocabulary tree (DPV-SLAM's DBoW2 baseline).
    Bovw {
        /// ORB as `cv::ORB::create()`.
        orb: OrbExtractor,
        /// The vocabulary.
        vocabulary: Box<Vocabulary>,
    },
    /// A dense model followed by PCA-whitening to a lower dimension
    /// (`y = P (x − μ) / ‖P (x − μ)‖₂`, see [`loopd_index::PcaWhitening`]).
    Whitened {
        /// The dense model (`Dense` or `DiskVlad`).
        inner: Box<PlaceModel>,
        /// The whitening, `D → d`.
        pca: Box<loopd_index::PcaWhitening>,
    },
}

impl PlaceModel {
    /// The backend family: `anyloc`, `disk-vlad` or `bovw`.
    pub fn backend(&self) -> String {
        match self {
            PlaceModel::Dense(d) => d.model_id().backend.clone(),
            PlaceModel::DiskVlad { features, .. } => {
                loopd_place::disk_vlad::backend_name(*features).into()
            }
            PlaceModel::Bovw { .. } => "bovw".into(),
            PlaceModel::Whitened { inner, .. } => inner.backend(),
        }
    }

    /// The local features whose descriptors the model aggregates (disk-vlad, xfeat-vlad; also
    /// under whitening); `None` for a model of its own (anyloc, bovw).
    pub fn aggregated_features(&self) -> Option<loopd_features::FeatureKind> {
        match self {
            PlaceModel::DiskVlad { features, .. } => Some(*features),
            PlaceModel::Whitened { inner, .. } => inner.aggregated_features(),
            PlaceModel::Dense(_) | PlaceModel::Bovw { .. } => None,
        }
    }

    /// Values per dense descriptor (after whitening); `None` for bovw.
    pub fn dense_dim(&self) -> Option<usize> {
        match self {
            PlaceModel::Dense(d) => Some(d.model_id().dim),
            PlaceModel::DiskVlad { vlad, .. } => Some(vlad.output_dim()),
            PlaceModel::Whitened { pca, .. } => Some(pca.out_dim()),
            PlaceModel::Bovw { .. } => None,
        }
    }

    /// Wraps a dense model in PCA-whitening; errors if `pca` takes another dimension than the
    /// model makes, or the model is bovw (whose bag-of-words vectors are sparse).
    pub fn whitened(self, pca: loopd_index::PcaWhitening) -> Result<Self> {
        let dim = match (&self, self.dense_dim()) {
            (PlaceModel::Dense(_) | PlaceModel::DiskVlad { .. }, Some(dim)) => dim,
            _ => {
                return Err(Error::FailedPrecondition(format!(
                    "[pipeline] whitening applies to anyloc and disk-vlad descriptors, not to {}: \
                     set whitening = \"\"",
                    self.backend()
                )));
            }
        };
        if pca.in_dim() != dim {
            return Err(Error::FailedPrecondition(format!(
                "[pipeline] whitening takes {}-D descriptors but {} makes {dim}-D ones: fit it \
                 for this backend and vocabulary with `loopd vocab whiten`",
                pca.in_dim(),
                self.backend()
            )));
        }
        Ok(PlaceModel::Whitened {
            inner: Box::new(self),
            pca: Box::new(pca),
        })
    }

    /// A stable id of model, weights, vocabulary and settings.
    pub fn model_id(&self) -> String {
        match self {
            PlaceModel::Dense(d) => format!(
                "{}:{}",
                d.model_id().backend,
                &d.model_id().fingerprint()[..16]
            ),
            PlaceModel::DiskVlad { id, .. } => id.clone(),
            PlaceModel::Bovw { vocabulary, orb } => {
                let p = orb.params();
                format!("bovw:{}:orb{}", vocabulary.model_id(), p.n_features)
            }
            PlaceModel::Whitened { inner, pca } => {
                format!(
                    "{}:pca{:016x}-d{}",
                    inner.model_id(),
                    pca.id(),
                    pca.out_dim()
                )
            }
        }
    }

    /// Describes an image whose DISK features (the verification ones) are `features`.
    pub fn describe(
        &self,
        image: &image::DynamicImage,
        features: &loopd_features::FeatureSet,
    ) -> Result<PlaceDescriptor> {
        match self {
            PlaceModel::DiskVlad { vlad, .. } => {
                if features.is_empty() {
                    return Err(Error::invalid(
                        "image",
                        format!("{} found no keypoint in it", features.model.name),
                    ));
                }
                Ok(PlaceDescriptor::Dense(
                    vlad.aggregate(&features.descriptors)?,
                ))
            }
            PlaceModel::Dense(d) => Ok(PlaceDescriptor::Dense(d.describe(image)?)),
            PlaceModel::Bovw { orb, vocabulary } => {
                let gray = GrayImage::from_dynamic(image);
                let f = orb.detect_and_compute(&gray);
                Ok(PlaceDescriptor::Bow(vocabulary.transform(&f.descriptors)))
            }
            PlaceModel::Whitened { inner, pca } => match inner.describe(image, features)? {
                PlaceDescriptor::Dense(x) => Ok(PlaceDescriptor::Dense(pca.apply(&x)?)),
                PlaceDescriptor::Bow(_) => Err(Error::Internal(
                    "PCA-whitening of a bag-of-words vector".into(),
                )),
            },
        }
    }

    /// An empty index for this model's descriptors; dense ones are stored in `precision` and
    /// scanned with `scan`.
    pub fn new_index(&self, scan: loopd_index::Scan, precision: Precision) -> PlaceIndex {
        let dense = |dim: usize| {
            let mut settings = DescriptorSettings::raw(self.model_id(), dim);
            if let PlaceModel::Whitened { pca, .. } = self {
                settings.whitening_id = Some(pca.id());
            }
            let id = settings.id();
            PlaceIndex::Dense {
                index: Box::new(FlatIndex::new(settings, precision).with_scan(scan)),
                settings: id,
                entries: Vec::new(),
            }
        };
        match self.dense_dim() {
            Some(dim) => dense(dim),
            None => PlaceIndex::Bow {
                db: BowDatabase::new(),
                entries: Vec::new(),
            },
        }
    }
}

/// Builds the bovw model from a vocabulary file.
pub fn bovw_model(vocabulary: &std::path::Path, features: usize) -> Result<PlaceModel> {
    let vocabulary = Vocabulary::load(vocabulary).map_err(|e| {
        Error::FailedPrecondition(format!(
            "cannot load the bovw vocabulary {}: {e}; build one with `loopd vocab build --kind bovw --images DIR --out FILE`",
            vocabulary.display()
        ))
    })?;
    let orb = OrbExtractor::new(OrbParams {
        n_features: features,
        ..OrbParams::default()
    })
    .map_err(|e| Error::Internal(format!("ORB: {e}")))?;
    Ok(PlaceModel::Bovw {
        orb,
        vocabulary: Box::new(vocabulary),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use loopd_bovw::BowVector;

    #[test]
    fn descriptors_round_trip_through_bytes() {
        let d = PlaceDescriptor::Dense(vec![0.5, -0.25, 1.0]);
        assert_eq!(
            PlaceDescriptor::from_bytes("f32", &d.to_bytes()).unwrap(),
            d
        );
        let b = PlaceDescriptor::Bow(BowVector(vec![(3, 0.5), (70000, 0.125)]));
        assert_eq!(
            PlaceDescriptor::from_bytes("bow", &b.to_bytes()).unwrap(),
            b
        );
        assert!(PlaceDescriptor::from_bytes("f32", &[0u8; 5]).is_err());
    }

    /// A disk-vlad model over 4 random unit centres (4 × 128 = 512-D VLAD).
    fn disk_vlad(rng: &mut impl rand::Rng) -> PlaceModel {
        let mut c: Vec<f32> = (0..4 * 128).map(|_| rng.random::<f32>() - 0.5).collect();
        c.chunks_exact_mut(128)
            .for_each(loopd_place::vlad::l2_normalize);
        let t = loopd_place::weights::HostTensor::new(vec![4, 128], c).unwrap();
        PlaceModel::DiskVlad {
            features: loopd_features::FeatureKind::Disk,
            vlad: Box::new(loopd_place::vlad::Vlad::new(&t).unwrap()),
            id: "disk-vlad:test".into(),
        }
    }

    /// 50 random unit DISK descriptors.
    fn features(rng: &mut impl rand::Rng) -> loopd_features::FeatureSet {
        let n = 50;
        let mut d: Vec<f32> = (0..n * 128).map(|_| rng.random::<f32>() - 0.5).collect();
        d.chunks_exact_mut(128)
            .for_each(loopd_place::vlad::l2_normalize);
        loopd_features::FeatureSet {
            model: loopd_features::ModelId {
                name: "synthetic".into(),
                weights_sha256: String::new(),
                config: loopd_features::DiskConfig::default(),
            },
            image_width: 8,
            image_height: 8,
            keypoints: vec![[1.0, 1.0]; n],
            scores: vec![1.0; n],
            descriptors: d,
        }
    }

    #[test]
    fn a_whitened_model_indexes_the_pca_of_its_descriptors_under_its_own_id() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let raw = disk_vlad(&mut rng);
        let img = image::DynamicImage::new_rgb8(8, 8);
        let sets: Vec<_> = (0..30).map(|_| features(&mut rng)).collect();
        let describe = |m: &PlaceModel, f| match m.describe(&img, f).unwrap() {
            PlaceDescriptor::Dense(v) => v,
            PlaceDescriptor::Bow(_) => unreachable!(),
        };
        let train: Vec<f32> = sets.iter().flat_map(|f| describe(&raw, f)).collect();
        let pca =
            loopd_index::PcaWhitening::fit(&train, 512, loopd_index::WhiteningConfig::new(16))
                .unwrap();
        let raw_id = raw.model_id();
        let w = raw.whitened(pca.clone()).unwrap();
        assert_eq!(w.backend(), "disk-vlad");
        assert!(w.model_id().starts_with(&raw_id) && w.model_id() != raw_id);
        // Each descriptor is the whitening of the raw one (checked against the index crate's
        // own apply on the raw VLAD, which the index tests check against an SVD).
        let raw_again = disk_vlad(&mut rand_chacha::ChaCha8Rng::seed_from_u64(11));
        let mut index = w.new_index(loopd_index::Scan::Full, Precision::F32);
        for (i, f) in sets.iter().enumerate() {
            let got = describe(&w, f);
            let want = pca.apply(&describe(&raw_again, f)).unwrap();
            assert_eq!(got.len(), 16);
            assert!(got.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-6));
            let key = PlaceKey {
                session_id: "s".into(),
                keyframe_id: i as u64,
                ordinal: i,
            };
            index.add(key, &PlaceDescriptor::Dense(got)).unwrap();
        }
        // A whitened descriptor finds itself; a raw 512-D one is refused by the 16-D index.
        let q = PlaceDescriptor::Dense(describe(&w, &sets[7]));
        let hits = index.search(&q, 1, &|_| true).unwrap();
        assert_eq!(hits[0].key.keyframe_id, 7);
        assert!((hits[0].score - 1.0).abs() < 1e-5);
        let raw_q = PlaceDescriptor::Dense(describe(&raw_again, &sets[7]));
        assert!(index.search(&raw_q, 1, &|_| true).is_err());
        // Whitening a model of another dimension is refused, naming both dimensions.
        let other_dim: Vec<f32> = train.iter().take(256 * 30).copied().collect();
        let other =
            loopd_index::PcaWhitening::fit(&other_dim, 256, loopd_index::WhiteningConfig::new(4))
                .unwrap();
        let err = disk_vlad(&mut rng)
            .whitened(other)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("256-D") && err.contains("512-D"), "{err}");
    }

    #[test]
    fn bow_index_returns_identical_vectors_first_and_honours_the_filter() {
        let mut idx = PlaceIndex::Bow {
            db: BowDatabase::new(),
            entries: Vec::new(),
        };
        let v = |w: &[u32]| {
            PlaceDescriptor::Bow(BowVector::from_pairs(w.iter().map(|&x| (x, 1.0)).collect()))
        };
        for (i, words) in [[1, 2, 3], [4, 5, 6], [1, 2, 7]].iter().enumerate() {
            let key = PlaceKey {
                session_id: "s".into(),
                keyframe_id: i as u64,
                ordinal: i,
            };
            idx.add(key, &v(words)).unwrap();
        }
        let hits = idx.search(&v(&[1, 2, 3]), 2, &|_| true).unwrap();
        assert_eq!(hits[0].key.keyframe_id, 0);
        assert!((hits[0].score - 1.0).abs() < 1e-12);
        assert_eq!(hits[1].key.keyframe_id, 2);
        let hits = idx.search(&v(&[1, 2, 3]), 2, &|k| k.ordinal != 0).unwrap();
        assert_eq!(hits[0].key.keyframe_id, 2);
    }
}
