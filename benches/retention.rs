//! Retention of trajectory revisions on a synthetic 10 000-keyframe map: the database after
//! `LOOPD_BENCH_REVISIONS` (default 30) optimisations of every keyframe, keeping every revision
//! and keeping the newest 2 (`[pipeline.optimisation] keep_revisions`, pruned after each
//! optimisation as the server does), side by side in one run.
//!
//! Keyframe images are 2 KiB of random bytes (thumbnail-sized, so the bench stays small; real
//! 640×480 JPEGs are ~50 KiB each and are not touched by this policy). Sizes are SQLite's own:
//! the file, its free pages, and the `optimised_poses` table (`dbstat`).
//!
//! Run: `cargo bench -p loopd --bench retention` (`LOOPD_BENCH_KEYFRAMES` changes the map size).

use loopd::domain::{Depth, ImageFormat, Intrinsics, KeyframePose, Pose, Session};
use loopd::store::{Store, StoredKeyframe};
use rand::{Rng, SeedableRng};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

struct Sizes {
    file: u64,
    free: u64,
    poses_table: u64,
    pose_rows: u64,
    seconds: f64,
}

fn run(keyframes: usize, revisions: u64, keep: u64) -> Sizes {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let intrinsics = Intrinsics::pinhole(500.0, 500.0, 320.0, 240.0, 640, 480);
    let s = Session::new("s", "synthetic", "m", intrinsics, 0.0);
    store.create_session(&s, None).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for k in 0..keyframes {
        let mut image = vec![0u8; 2048];
        rng.fill(&mut image[..]);
        store
            .insert_keyframe(&StoredKeyframe {
                session_id: "s".into(),
                keyframe_id: k as u64,
                timestamp: k as f64 * 0.25,
                world_from_camera: Pose::from_array([
                    k as f64 * 0.01,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    1.0,
                ]),
                image_format: ImageFormat::Jpeg,
                image,
                depth: Depth::None,
                applied_revision: 0,
                content_hash: (k as u64).to_le_bytes().to_vec(),
                received_at: 0.0,
            })
            .unwrap();
    }
    let t = std::time::Instant::now();
    for r in 1..=revisions {
        let poses: Vec<KeyframePose> = (0..keyframes as u64)
            .map(|k| KeyframePose {
                keyframe_id: k,
                timestamp: k as f64 * 0.25,
                world_from_camera: Pose::from_array([
                    k as f64 * 0.01 + r as f64 * 1e-4,
                    rng.random::<f64>() * 1e-3,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    1.0,
                ]),
                scale: 1.0,
            })
            .collect();
        store.add_revision("s", "bench", &poses).unwrap();
        if keep > 0 {
            store.prune_revisions(&["s".to_string()], keep).unwrap();
        }
    }
    let seconds = t.elapsed().as_secs_f64();
    store.checkpoint();
    let (file, free) = store.file_bytes().unwrap();
    let (poses_table, pose_rows) = store.table_bytes("optimised_poses").unwrap();
    Sizes {
        file,
        free,
        poses_table,
        pose_rows,
        seconds,
    }
}

fn main() {
    let keyframes = env("LOOPD_BENCH_KEYFRAMES", 10_000);
    let revisions = env("LOOPD_BENCH_REVISIONS", 30) as u64;
    println!("{keyframes} keyframes, {revisions} optimisations of every keyframe\n");
    println!(
        "| keep_revisions | file MiB | free MiB | optimised_poses MiB | pose rows | seconds (revisions + pruning) |"
    );
    println!("|---|---|---|---|---|---|");
    let all = run(keyframes, revisions, 0);
    let two = run(keyframes, revisions, 2);
    for (name, s) in [("0 (all)", &all), ("2", &two)] {
        let mib = |b: u64| b as f64 / (1 << 20) as f64;
        println!(
            "| {name} | {:.1} | {:.1} | {:.1} | {} | {:.2} |",
            mib(s.file),
            mib(s.free),
            mib(s.poses_table),
            s.pose_rows,
            s.seconds
        );
    }
    println!(
        "\nkeep 2 / keep all: file {:.3}, optimised_poses {:.3}, time {:.2}",
        two.file as f64 / all.file as f64,
        two.poses_table as f64 / all.poses_table as f64,
        two.seconds / all.seconds
    );
}
