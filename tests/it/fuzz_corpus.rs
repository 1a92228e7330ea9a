//! The fuzz targets' committed corpora (`fuzz/corpus/<target>/`, grown and minimised by
//! cargo-fuzz) replayed through the same entry points on the stable build: every input that
//! libFuzzer found interesting must still return without a panic. Each target must have a corpus,
//! and each corpus directory a target.

use std::collections::BTreeSet;
use std::path::PathBuf;

#[test]
fn every_fuzz_corpus_input_returns_without_a_panic() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    let names: BTreeSet<&str> = loopd::fuzz::TARGETS.iter().map(|t| t.0).collect();
    let dirs: BTreeSet<String> = std::fs::read_dir(&root)
        .expect("fuzz/corpus")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        dirs.iter().map(String::as_str).collect::<BTreeSet<_>>(),
        names,
        "fuzz/corpus/ and loopd::fuzz::TARGETS disagree"
    );
    let mut total = 0;
    for (name, target) in loopd::fuzz::TARGETS {
        let mut n = 0;
        for e in std::fs::read_dir(root.join(name)).unwrap() {
            let data = std::fs::read(e.unwrap().path()).unwrap();
            target(&data);
            n += 1;
        }
        assert!(n > 0, "the corpus of {name} is empty");
        total += n;
    }
    eprintln!("{total} corpus inputs replayed");
}
