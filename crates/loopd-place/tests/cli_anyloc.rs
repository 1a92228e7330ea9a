//! `loopd vocab build` → `loopd describe` → `loopd eval vpr` on the tiny random DINOv2 of the
//! fixtures: the commands parse, write a vocabulary with the right shape and provenance, and
//! retrieval of a folder against itself finds every image first (each descriptor is its own
//! nearest neighbour, similarity 1).

use std::path::PathBuf;

use clap::Parser;
use loopd_place::cli::{
    DescribeArgs, EvalVprArgs, VocabCommand, eval_vpr, run_describe, run_vocab,
};
use loopd_place::vocab::Vocabulary;

#[derive(Parser)]
enum Cmd {
    Describe(DescribeArgs),
    #[command(subcommand)]
    Vocab(VocabCommand),
    Vpr(EvalVprArgs),
}

fn parse(args: &[&str]) -> Cmd {
    Cmd::try_parse_from(std::iter::once("loopd").chain(args.iter().copied())).expect("parse")
}

#[test]
fn vocab_describe_and_eval_run_end_to_end() {
    let dir = std::env::temp_dir().join(format!("loopd-place-cli-{}", std::process::id()));
    let imgs = dir.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    for i in 0..4u32 {
        let img = image::RgbImage::from_fn(90, 70, |x, y| {
            image::Rgb([
                (x * (i + 1) * 7 % 256) as u8,
                (y * 5 + i * 60) as u8,
                ((x + y) * (i + 2) % 256) as u8,
            ])
        });
        img.save(imgs.join(format!("Image{i:03}.png"))).unwrap();
    }
    let gt = dir.join("gt.csv");
    std::fs::write(&gt, "query_index,ref_indices\n0,0\n1,1\n2,2\n3,3\n").unwrap();
    let weights: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "tests/fixtures/dinov2/vit_tiny_gelu_hf.safetensors",
    ]
    .iter()
    .collect();
    let w = weights.to_str().unwrap();
    let vocab = dir.join("vocab.safetensors");
    let v = vocab.to_str().unwrap();
    let common = [
        "--dinov2",
        w,
        "--dinov2-heads",
        "4",
        "--layer",
        "1",
        "--resize",
        "none",
    ];

    let mut args = vec![
        "vocab",
        "build",
        "--images",
        imgs.to_str().unwrap(),
        "--clusters",
        "3",
        "--out",
        v,
    ];
    args.extend(["--vocab-resize", "56x84"]);
    args.extend(common);
    let Cmd::Vocab(cmd) = parse(&args) else {
        unreachable!()
    };
    run_vocab(cmd).unwrap();
    let voc = Vocabulary::load(&vocab, Some(3)).unwrap();
    assert_eq!(voc.centres.shape, vec![3, 64]);
    assert_eq!(voc.descriptor(), Some("dinov2_custom64/l1/value"));
    // 4 images × (56/14)·(84/14) = 24 patches each.
    assert_eq!(voc.metadata["descriptors"], "96");

    let out = dir.join("d.json");
    let img0 = imgs.join("Image000.png");
    let mut args = vec![
        "describe",
        img0.to_str().unwrap(),
        "--vocab",
        v,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(common);
    let Cmd::Describe(a) = parse(&args) else {
        unreachable!()
    };
    run_describe(a).unwrap();
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(json["descriptor"].as_array().unwrap().len(), 3 * 64);
    assert_eq!(json["model_id"]["backend"], "anyloc");

    let i = imgs.to_str().unwrap();
    let mut args = vec![
        "vpr",
        "--db",
        i,
        "--query",
        i,
        "--gt",
        gt.to_str().unwrap(),
        "--vocab",
        v,
        "--ks",
        "1,2",
    ];
    args.extend(common);
    let Cmd::Vpr(a) = parse(&args) else {
        unreachable!()
    };
    let table = eval_vpr(&a).unwrap();
    assert_eq!(table[0].1, vec![1.0, 1.0]);

    // Bad input is refused with a message naming the problem.
    let mut args = vec!["describe", img0.to_str().unwrap(), "--vocab", v];
    args.extend(["--dinov2", w, "--dinov2-heads", "4", "--layer", "7"]);
    let Cmd::Describe(a) = parse(&args) else {
        unreachable!()
    };
    let err = run_describe(a).unwrap_err().to_string();
    assert!(err.contains("layer 7"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
