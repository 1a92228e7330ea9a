//! AnyLoc preprocessing, VLAD, k-means and vocabulary loading against the Python references
//! (`tools/reference/dinov2/make_fixtures.py`: torchvision preprocessing, a NumPy
//! transcription of AnyLoc's VLAD, fast_pytorch_kmeans 0.1.6, a `torch.save`d tensor).

use std::path::PathBuf;

use loopd_place::anyloc::{ResizeRule, preprocess_rgb};
use loopd_place::kmeans::{KMeansConfig, kmeans_cosine, kmeans_cosine_from};
use loopd_place::vlad::Vlad;
use loopd_place::vocab::Vocabulary;
use loopd_place::weights::{WeightMap, read_i64_safetensors};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn preprocessing_matches_torchvision() {
    let path = fixture("anyloc_preprocess.safetensors");
    let (shape, img) = read_i64_safetensors(&path, "image_u8").unwrap();
    let img: Vec<u8> = img.into_iter().map(|v| v as u8).collect();
    let want = WeightMap::from_safetensors(&path).unwrap();
    let want = want.get("pixels").unwrap();
    let got = preprocess_rgb(
        &img,
        (shape[0], shape[1]),
        ResizeRule::LongSide { max_side: 40 },
        14,
    )
    .unwrap();
    assert_eq!(vec![3, got.height, got.width], want.shape);
    let e = max_abs_diff(&got.chw, &want.data);
    assert!(e <= 1e-5, "max abs diff {e}");
}

#[test]
fn vlad_matches_numpy_transcription_of_anyloc() {
    let path = fixture("vlad.safetensors");
    let w = WeightMap::from_safetensors(&path).unwrap();
    let vlad = Vlad::new(w.get("centres").unwrap()).unwrap();
    let descs = &w.get("descs").unwrap().data;
    let (_, labels) = read_i64_safetensors(&path, "labels").unwrap();
    let got_labels: Vec<i64> = vlad.assign(descs).into_iter().map(|l| l as i64).collect();
    assert_eq!(got_labels, labels);
    let got = vlad.aggregate(descs).unwrap();
    let e = max_abs_diff(&got, &w.get("vlad").unwrap().data);
    assert!(e <= 1e-5, "max abs diff {e}");
    // The fixture has an empty last cluster: its block must be exactly zero.
    let d = vlad.dim();
    assert!(got[(vlad.clusters() - 1) * d..].iter().all(|v| *v == 0.0));
    let norm: f32 = got.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5);
}

#[test]
fn kmeans_matches_fast_pytorch_kmeans_from_the_same_init() {
    let path = fixture("kmeans.safetensors");
    let w = WeightMap::from_safetensors(&path).unwrap();
    let x = &w.get("x").unwrap().data;
    let dim = w.get("x").unwrap().shape[1];
    let (_, init_idx) = read_i64_safetensors(&path, "init_idx").unwrap();
    let init: Vec<f32> = init_idx
        .iter()
        .flat_map(|&i| x[i as usize * dim..(i as usize + 1) * dim].iter().copied())
        .collect();
    let res = kmeans_cosine_from(x, dim, init, 100, 1e-4).unwrap();
    let e = max_abs_diff(&res.centres, &w.get("centres").unwrap().data);
    assert!(e <= 1e-5, "centres max abs diff {e}");
    let (_, labels) = read_i64_safetensors(&path, "labels").unwrap();
    let got: Vec<i64> = res.labels.iter().map(|&l| l as i64).collect();
    assert_eq!(got, labels);
    assert!(res.converged);
}

#[test]
fn seeded_kmeans_is_reproducible_and_refuses_too_few_points() {
    let w = WeightMap::from_safetensors(&fixture("kmeans.safetensors")).unwrap();
    let x = &w.get("x").unwrap().data;
    let cfg = KMeansConfig {
        clusters: 6,
        seed: 3,
        ..KMeansConfig::default()
    };
    let a = kmeans_cosine(x, 8, &cfg).unwrap();
    let b = kmeans_cosine(x, 8, &cfg).unwrap();
    assert_eq!(a, b);
    let err = kmeans_cosine(&x[..8 * 4], 8, &cfg).unwrap_err().to_string();
    assert!(err.contains("at least K = 6"), "{err}");
}

#[test]
fn bare_torch_tensor_vocabulary_loads_and_round_trips() {
    let want = WeightMap::from_safetensors(&fixture("vlad.safetensors")).unwrap();
    let want = want.get("centres").unwrap();
    let v = Vocabulary::load(&fixture("c_centers_k8.pt"), Some(8)).unwrap();
    assert_eq!(&v.centres, want);
    let err = Vocabulary::load(&fixture("c_centers_k8.pt"), Some(32))
        .unwrap_err()
        .to_string();
    assert!(err.contains("saved tensor has size [8, 16]"), "{err}");
    let dir = std::env::temp_dir().join(format!("loopd-vocab-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("v.safetensors");
    let mut v2 = v.clone();
    v2.metadata
        .insert("descriptor".into(), "test/l0/value".into());
    v2.save(&out).unwrap();
    let back = Vocabulary::load(&out, Some(8)).unwrap();
    assert_eq!(back.centres, v.centres);
    assert_eq!(back.descriptor(), Some("test/l0/value"));
    std::fs::remove_dir_all(&dir).ok();
}
