//! Odometry throughput at 640×480 on one core, and peak memory: the odometry alone and with its
//! proximity loop closure, side by side in one run.
//!
//! Runs the odometry over the shared TUM fr1/rpy sequence (640×480, `LOOPD_SHARED` or the
//! `shared/data` found above this crate) and prints, per configuration and stage, wall time and process CPU time
//! (the machine may be shared: CPU time is the one-core cost), frames per second and the peak
//! resident memory (`VmHWM` from /proc/self/status). The odometry is single-threaded.
//!
//! `cargo bench -p loopd-client --bench vo_fps [-- FRAMES]`

use std::path::PathBuf;
use std::time::Instant;

use loopd_client::dataset;
use loopd_client::vo::image::ImageF32;
use loopd_client::vo::{VoConfig, VoRunner};

fn shared_data() -> PathBuf {
    if let Ok(s) = std::env::var("LOOPD_SHARED") {
        return PathBuf::from(s).join("data");
    }
    let mut dir = Some(std::path::Path::new(env!("CARGO_MANIFEST_DIR")));
    while let Some(d) = dir {
        if d.join("shared/data").is_dir() {
            return d.join("shared/data");
        }
        dir = d.parent();
    }
    panic!("shared/data not found; set LOOPD_SHARED");
}

/// Process CPU time (user + system) in seconds, from /proc/self/stat (clock ticks of 1/100 s).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields after the command: state is index 0, utime 11, stime 12.
    (tick(11) + tick(12)) / 100.0
}

fn vm_hwm_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// Wall and CPU seconds of one run: decode + undistort, odometry, end to end; peak memory so far.
struct Run {
    frames: usize,
    decode: (f64, f64),
    odometry: (f64, f64),
    total: (f64, f64),
    keyframes: usize,
    peak_mib: f64,
    proximity: loopd_client::vo::proximity::ProximityStats,
}

fn run(frames_wanted: usize, cfg: VoConfig) -> Run {
    let ds = dataset::open(&shared_data().join("tum_fr1_rpy"), None).expect("open tum_fr1_rpy");
    let n = ds.frames.len().min(frames_wanted);
    let mut runner = VoRunner::new(ds, cfg).expect("camera");
    ODO.with(|o| *o.borrow_mut() = (0.0, 0.0));
    // Decode + undistort is kept out of the odometry timing.
    let (t0, c0) = (Instant::now(), cpu_seconds());
    let mut prepared = Vec::with_capacity(100);
    type Prepared = Vec<(usize, f64, (ImageF32, Vec<bool>))>;
    let track = |runner: &mut VoRunner, prepared: &mut Prepared| {
        let (t1, c1) = (Instant::now(), cpu_seconds());
        for (i, ts, (img, valid)) in prepared.drain(..) {
            runner.odometry.track(i, ts, img, &valid);
        }
        ODO.with(|o| {
            let mut o = o.borrow_mut();
            o.0 += t1.elapsed().as_secs_f64();
            o.1 += cpu_seconds() - c1;
        });
    };
    for k in 0..n {
        let f = runner.dataset.frames[k].clone();
        let gray = runner.dataset.load_gray(&f).expect("frame");
        prepared.push((
            f.index,
            f.timestamp_s,
            runner.camera.prepare(&gray).expect("size"),
        ));
        // Keep memory bounded: run the odometry in chunks of 100 frames.
        if prepared.len() == 100 {
            track(&mut runner, &mut prepared);
        }
    }
    track(&mut runner, &mut prepared);
    let (t1, c1) = (Instant::now(), cpu_seconds());
    runner.odometry.finish();
    let total = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
    let odometry = ODO.with(|o| {
        let o = o.borrow();
        (o.0 + t1.elapsed().as_secs_f64(), o.1 + cpu_seconds() - c1)
    });
    Run {
        frames: n,
        decode: (total.0 - odometry.0, total.1 - odometry.1),
        odometry,
        total,
        keyframes: runner.odometry.n_keyframes(),
        peak_mib: vm_hwm_kib() as f64 / 1024.0,
        proximity: runner.odometry.proximity_stats(),
    }
}

fn main() {
    let frames_wanted: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(usize::MAX);
    let mut alone = VoConfig::default();
    alone.proximity.enabled = false;
    // Odometry alone first: the peak memory is the process's, so the second run's includes it.
    let a = run(frames_wanted, alone);
    let p = run(frames_wanted, VoConfig::default());
    println!(
        "odometry on tum_fr1_rpy, {} frames of 640x480, one thread; alone, then with its \
         proximity loop closure, in one process",
        a.frames
    );
    println!("| run | stage | wall s | CPU s | FPS (wall) | FPS (CPU) |");
    println!("|---|---|---|---|---|---|");
    for (name, r) in [("alone", &a), ("proximity", &p)] {
        for (stage, (wall, cpu)) in [
            ("decode + undistort", r.decode),
            ("odometry (track + BA)", r.odometry),
            ("end to end", r.total),
        ] {
            println!(
                "| {name} | {stage} | {wall:.2} | {cpu:.2} | {:.1} | {:.1} |",
                r.frames as f64 / wall,
                r.frames as f64 / cpu.max(1e-9)
            );
        }
    }
    println!(
        "end-to-end CPU time, proximity / alone: {:.3}; proximity attempts {:.2} s CPU-wall \
         ({} attempts, {} pairs, {} loop edges, {} global adjustments)",
        p.total.1 / a.total.1.max(1e-9),
        p.proximity.seconds,
        p.proximity.attempts,
        p.proximity.pairs,
        p.proximity.edges,
        p.proximity.global_adjustments
    );
    println!(
        "keyframes in graph: {} / {}; peak memory (VmHWM): {:.1} MiB alone, {:.1} MiB after both",
        a.keyframes, p.keyframes, a.peak_mib, p.peak_mib
    );
}

thread_local! {
    static ODO: std::cell::RefCell<(f64, f64)> = const { std::cell::RefCell::new((0.0, 0.0)) };
}
