//! DINOv2 parity against the official PyTorch model and Hugging Face transformers
//! (fixtures from `tools/reference/dinov2/make_fixtures.py`: random small ViTs, weights in
//! both layouts, reference facets at an input size that forces pos-embed interpolation).

use std::path::PathBuf;

use burn::tensor::{Device, Tensor, TensorData};
use loopd_place::dinov2::{BlockKernels, DinoV2, Facet, PosEmbedInterpolation};
use loopd_place::weights::{HostTensor, WeightMap, read_safetensors_metadata};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// max |a − b| / max |b|.
fn rel_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    diff / scale
}

struct Ref {
    tensors: WeightMap,
    layer: usize,
    heads: usize,
}

fn load_ref(name: &str) -> Ref {
    let path = fixture(&format!("dinov2/{name}_ref.safetensors"));
    let meta = read_safetensors_metadata(&path).expect("metadata");
    Ref {
        tensors: WeightMap::from_safetensors(&path).expect("reference"),
        layer: meta["layer"].parse().expect("layer"),
        heads: meta["heads"].parse().expect("heads"),
    }
}

fn pixels(r: &Ref, device: &Device) -> Tensor<4> {
    let p: &HostTensor = r.tensors.get("pixels").expect("pixels");
    let [c, h, w] = p.shape[..] else {
        panic!("pixels shape")
    };
    Tensor::from_data(TensorData::new(p.data.clone(), [1, c, h, w]), device)
}

fn to_vec(t: Tensor<3>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("f32 data")
}

const CONFIGS: [&str; 3] = ["vit_tiny_gelu", "vit_tiny_reg4", "vit_tiny_swiglu"];

fn check_layout(file_suffix: &str, kernels: BlockKernels) {
    let device = Device::flex();
    for name in CONFIGS {
        let r = load_ref(name);
        let path = fixture(&format!("dinov2/{name}_{file_suffix}"));
        let model = DinoV2::load_with(&path, Some(r.heads), &device, kernels).expect("load");
        for facet in [Facet::Query, Facet::Key, Facet::Value, Facet::Token] {
            let got = to_vec(
                model
                    .patch_facet(pixels(&r, &device), r.layer, facet)
                    .expect("facet"),
            );
            let want = &r.tensors.get(facet.name()).expect("reference facet").data;
            let e = rel_err(&got, want);
            assert!(
                e <= 1e-4,
                "{name} {file_suffix} {kernels:?} {}: relative error {e}",
                facet.name()
            );
        }
        let got = to_vec(
            model
                .forward_features(pixels(&r, &device))
                .expect("forward"),
        );
        let e = rel_err(&got, &r.tensors.get("x_norm").expect("x_norm").data);
        assert!(
            e <= 1e-4,
            "{name} {file_suffix} {kernels:?} x_norm: relative error {e}"
        );
    }
}

/// On burn's CPU device the blocks run as host kernels (faer GEMMs, fused row passes).
#[test]
fn official_pth_layout_matches_official_model() {
    check_layout("official.pth", BlockKernels::Auto);
}

#[test]
fn hugging_face_layout_matches_official_model() {
    check_layout("hf.safetensors", BlockKernels::Auto);
}

/// The same model in burn's own operations (what the wgpu and cuda devices run).
#[test]
fn burn_operations_match_official_model() {
    check_layout("official.pth", BlockKernels::Burn);
}

/// The host kernels run a batch image by image: each image of a batch of two gets the features
/// it gets alone (and the second image differs from the first, so a mix-up would show).
#[test]
fn a_batch_of_two_images_gives_each_image_its_own_features() {
    let device = Device::flex();
    let r = load_ref("vit_tiny_reg4");
    let path = fixture("dinov2/vit_tiny_reg4_official.pth");
    let model = DinoV2::load(&path, Some(r.heads), &device).expect("load");
    let a = pixels(&r, &device);
    let b = a.clone().flip([3]);
    let both = Tensor::cat(vec![a.clone(), b.clone()], 0);
    let got = to_vec(model.patch_facet(both, r.layer, Facet::Value).unwrap());
    let alone_a = to_vec(model.patch_facet(a, r.layer, Facet::Value).unwrap());
    let alone_b = to_vec(model.patch_facet(b, r.layer, Facet::Value).unwrap());
    let half = got.len() / 2;
    assert!(
        rel_err(&alone_a, &alone_b) > 1e-2,
        "the two images must differ"
    );
    assert!(rel_err(&got[..half], &alone_a) <= 1e-6);
    assert!(rel_err(&got[half..], &alone_b) <= 1e-6);
}

#[test]
fn size_interpolation_matches_transformers_and_differs_from_official() {
    let device = Device::flex();
    let r = load_ref("vit_tiny_gelu");
    let path = fixture("dinov2/vit_tiny_gelu_hf.safetensors");
    let mut model = DinoV2::load(&path, Some(r.heads), &device).expect("load");
    let hf_value = &r.tensors.get("hf_value").expect("hf_value").data;
    let official = to_vec(
        model
            .patch_facet(pixels(&r, &device), r.layer, Facet::Value)
            .unwrap(),
    );
    // The two interpolation rules give visibly different features: the test can tell them apart.
    assert!(rel_err(&official, hf_value) > 1e-2);
    model.set_interpolation(PosEmbedInterpolation::Size);
    let got = to_vec(
        model
            .patch_facet(pixels(&r, &device), r.layer, Facet::Value)
            .unwrap(),
    );
    let e = rel_err(&got, hf_value);
    assert!(e <= 1e-4, "size-mode value: relative error {e}");
    let got = to_vec(model.forward_features(pixels(&r, &device)).unwrap());
    let e = rel_err(&got, &r.tensors.get("hf_x_norm").unwrap().data);
    assert!(e <= 1e-4, "size-mode x_norm: relative error {e}");
}

#[test]
fn bad_inputs_are_refused_with_clear_errors() {
    let device = Device::flex();
    let r = load_ref("vit_tiny_reg4");
    let model = DinoV2::load(
        &fixture("dinov2/vit_tiny_reg4_official.pth"),
        Some(r.heads),
        &device,
    )
    .expect("load");
    assert_eq!(model.config().num_register_tokens, 4);
    let odd = Tensor::<4>::zeros([1, 3, 30, 28], &device);
    let err = model
        .patch_facet(odd, 0, Facet::Value)
        .unwrap_err()
        .to_string();
    assert!(err.contains("multiples of 14"), "{err}");
    let err = model
        .patch_facet(pixels(&r, &device), 9, Facet::Value)
        .unwrap_err()
        .to_string();
    assert!(err.contains("layer 9"), "{err}");
    // Heads that do not divide the width.
    let err = DinoV2::load(
        &fixture("dinov2/vit_tiny_reg4_official.pth"),
        Some(5),
        &device,
    )
    .err()
    .expect("must fail")
    .to_string();
    assert!(err.contains("multiple of num_heads"), "{err}");
}

#[test]
fn anyloc_pipeline_is_vlad_of_normalised_reference_facets() {
    use loopd_place::anyloc::{AnyLoc, AnyLocSettings, FacetExtractor, Normalised, ResizeRule};
    use loopd_place::kmeans::{KMeansConfig, kmeans_cosine};
    use loopd_place::vlad::{Vlad, l2_normalize};
    use loopd_place::vocab::Vocabulary;

    let device = Device::flex();
    let r = load_ref("vit_tiny_swiglu");
    let model = DinoV2::load(
        &fixture("dinov2/vit_tiny_swiglu_official.pth"),
        Some(r.heads),
        &device,
    )
    .expect("load");
    let settings = AnyLocSettings {
        layer: r.layer,
        facet: Facet::Value,
        resize: ResizeRule::None,
        interpolation: PosEmbedInterpolation::OfficialOffset,
    };
    let extractor = FacetExtractor::new(model, settings).unwrap();
    // Reference value facet, each patch L2-normalised (AnyLoc's norm_descs).
    let value = r.tensors.get("value").unwrap();
    let c = value.shape[1];
    let mut want_patches = value.data.clone();
    want_patches.chunks_exact_mut(c).for_each(l2_normalize);
    let p = r.tensors.get("pixels").unwrap();
    let img = Normalised {
        chw: p.data.clone(),
        height: p.shape[1],
        width: p.shape[2],
    };
    let got_patches = extractor.patch_descriptors(&img).unwrap();
    assert!(rel_err(&got_patches.data, &want_patches) <= 1e-4);
    // A vocabulary of 4 centres trained on other descriptors (the key facet: centres that are
    // the means of the very same patches make every residual sum cancel to rounding noise);
    // the whole pipeline must give the VLAD of the reference patches.
    let mut keys = r.tensors.get("key").unwrap().data.clone();
    keys.chunks_exact_mut(c).for_each(l2_normalize);
    let km = kmeans_cosine(
        &keys,
        c,
        &KMeansConfig {
            clusters: 4,
            seed: 1,
            ..Default::default()
        },
    )
    .unwrap();
    let vocab = Vocabulary {
        centres: HostTensor::new(vec![4, c], km.centres).unwrap(),
        metadata: Default::default(),
    };
    let want = Vlad::new(&vocab.centres)
        .unwrap()
        .aggregate(&want_patches)
        .unwrap();
    let anyloc = AnyLoc::new(extractor, &vocab, "test".into()).unwrap();
    let got = anyloc.describe_normalised(&img).unwrap();
    let e = rel_err(&got, &want);
    assert!(e <= 1e-4, "VLAD relative error {e}");
    assert_eq!(got.len(), 4 * c);
}

/// burn 0.22.1's PyTorch reader (through zip 9.9.0) refuses a valid torch 2.15 archive whose
/// record name is 21 characters long ("Invalid Central Directory header"); `torch.load` and
/// Python's `zipfile` read it. Un-ignore when burn's reader is fixed.
#[test]
#[ignore = "upstream bug in burn 0.22.1 pytorch-reader / zip 9.9.0"]
fn torch_archive_with_21_character_record_name_loads() {
    let w = WeightMap::from_pytorch(&fixture("torch_zip_name_len_21.pth")).expect("load");
    assert_eq!(w.get("cls_token").unwrap().shape, vec![1, 1, 4]);
}
