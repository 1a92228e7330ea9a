//! Odometry throughput at 640×480 on one core, and peak memory.
//!
//! Runs the odometry over the shared TUM fr1/rpy sequence (640×480, `LOOPD_SHARED` or the
//! `shared/data` found above this crate) and prints, per stage, wall time and process CPU time
//! (the machine may be shared: CPU time is the one-core cost), frames per second and the peak
//! resident memory (`VmHWM` from /proc/self/status). The odometry is single-threaded.
//!
//! `cargo bench -p loopd-client --bench vo_fps [-- FRAMES]`

use std::path::PathBuf;
use std::time::Instant;

use loopd_client::dataset;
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

fn main() {
    let frames_wanted: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(usize::MAX);
    let ds = dataset::open(&shared_data().join("tum_fr1_rpy"), None).expect("open tum_fr1_rpy");
    let n = ds.frames.len().min(frames_wanted);
    let (w, h) = (ds.camera.width, ds.camera.height);
    let mut runner = VoRunner::new(ds, VoConfig::default()).expect("camera");
    // Stage 1: decode + undistort, kept out of the odometry timing.
    let (t0, c0) = (Instant::now(), cpu_seconds());
    let mut prepared = Vec::with_capacity(n);
    for f in runner.dataset.frames[..n].iter().cloned() {
        let gray = runner.dataset.load_gray(&f).expect("frame");
        prepared.push((
            f.index,
            f.timestamp_s,
            runner.camera.prepare(&gray).expect("size"),
        ));
        if prepared.len() % 100 == 0 {
            // Keep memory bounded: run the odometry in chunks of 100 frames.
            let (t1, c1) = (Instant::now(), cpu_seconds());
            for (i, ts, (img, valid)) in prepared.drain(..) {
                runner.odometry.track(i, ts, img, &valid);
            }
            ODO.with(|o| {
                let mut o = o.borrow_mut();
                o.0 += t1.elapsed().as_secs_f64();
                o.1 += cpu_seconds() - c1;
            });
        }
    }
    let (t1, c1) = (Instant::now(), cpu_seconds());
    for (i, ts, (img, valid)) in prepared.drain(..) {
        runner.odometry.track(i, ts, img, &valid);
    }
    runner.odometry.finish();
    let total_wall = t0.elapsed().as_secs_f64();
    let total_cpu = cpu_seconds() - c0;
    let (odo_wall, odo_cpu) = ODO.with(|o| {
        let o = o.borrow();
        (o.0 + t1.elapsed().as_secs_f64(), o.1 + cpu_seconds() - c1)
    });
    let traj = runner.trajectory();
    println!("odometry on tum_fr1_rpy, {n} frames of {w}x{h}, one thread");
    println!("| stage | wall s | CPU s | FPS (wall) | FPS (CPU) |");
    println!("|---|---|---|---|---|");
    let row = |name: &str, wall: f64, cpu: f64| {
        println!(
            "| {name} | {wall:.2} | {cpu:.2} | {:.1} | {:.1} |",
            n as f64 / wall,
            n as f64 / cpu.max(1e-9)
        )
    };
    row(
        "decode + undistort",
        total_wall - odo_wall,
        total_cpu - odo_cpu,
    );
    row("odometry (track + BA)", odo_wall, odo_cpu);
    row("end to end", total_wall, total_cpu);
    println!(
        "poses: {}, keyframes in graph: {}, peak memory (VmHWM): {:.1} MiB",
        traj.len(),
        runner.odometry.n_keyframes(),
        vm_hwm_kib() as f64 / 1024.0
    );
}

thread_local! {
    static ODO: std::cell::RefCell<(f64, f64)> = const { std::cell::RefCell::new((0.0, 0.0)) };
}
