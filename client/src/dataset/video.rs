//! Video files (`mp4`, `mkv`, `avi`, `mov`, `webm`, `m4v`) as datasets, decoded by the `ffmpeg`
//! program (a subprocess: Debian's `ffmpeg` package; no libav binding to build), probed by
//! `ffprobe`.
//!
//! Timestamps are the container's: the first video stream's packet presentation times
//! (`ffprobe -show_entries packet=pts_time`, sorted into presentation order), in seconds. Frames
//! are decoded in order by one long-lived `ffmpeg -fps_mode passthrough … -pix_fmt rgb24 -`
//! (no frame dropped or duplicated) into a cache of the last [`CACHE_FRAMES`] frames; a frame
//! older than the cache restarts the decoder from the start. The intrinsics come from `--calib`.
//!
//! A **live camera** (a V4L2 device, `/dev/videoN`) goes through `ffmpeg -f v4l2` the same way,
//! with two differences: frames are stamped by the host clock when they arrive (seconds since the
//! Unix epoch), and a reader thread keeps only the newest frame not yet taken, so an odometry
//! slower than the camera works on fresh frames (the ones skipped are counted, not queued).

use std::collections::VecDeque;
use std::ffi::OsStr;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};

/// Decoded frames kept for reading back (a keyframe is sent some frames after it was tracked).
pub const CACHE_FRAMES: usize = 96;

/// File extensions read as videos.
pub const VIDEO_EXTENSIONS: [&str; 6] = ["mp4", "mkv", "avi", "mov", "webm", "m4v"];

/// Whether `path` names a video file by its extension.
pub fn looks_like_video(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// Why a video cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct VideoError {
    pub path: PathBuf,
    pub message: String,
}

#[derive(Default)]
struct Decoder {
    child: Option<(Child, ChildStdout)>,
    /// Index of the next frame the running decoder will output (of a live camera: hand out).
    next: usize,
    cache: VecDeque<(usize, Arc<image::RgbImage>)>,
    restarts: usize,
}

impl Decoder {
    fn cached(&self, index: usize) -> Option<Arc<image::RgbImage>> {
        self.cache
            .iter()
            .find(|(i, _)| *i == index)
            .map(|(_, img)| img.clone())
    }

    /// Keeps frame `next` in the cache (at most `capacity` frames) and moves on to the next.
    fn keep(&mut self, img: image::RgbImage, capacity: usize) {
        self.cache.push_back((self.next, Arc::new(img)));
        if self.cache.len() > capacity {
            self.cache.pop_front();
        }
        self.next += 1;
    }
}

/// `ffmpeg -hide_banner -loglevel error -nostdin <input> -map 0:v:0 <output> -f rawvideo
/// -pix_fmt rgb24 -`, its stdout piped.
fn spawn_ffmpeg(
    label: &Path,
    input: &[&OsStr],
    output: &[&str],
    stderr: Stdio,
) -> Result<Child, VideoError> {
    Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-nostdin"])
        .args(input)
        .args(["-map", "0:v:0"])
        .args(output)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(stderr)
        .spawn()
        .map_err(|e| VideoError {
            path: label.to_path_buf(),
            message: format!(
                "cannot run ffmpeg ({e}); install it (Debian: `apt-get install ffmpeg`)"
            ),
        })
}

/// An opened video: size, frame timestamps, and its decoder.
pub struct Video {
    pub path: PathBuf,
    pub width: u32,
    pub height: u32,
    /// Presentation time of every frame, seconds, increasing.
    pub timestamps: Vec<f64>,
    decoder: Mutex<Decoder>,
    cache_frames: usize,
    live: Option<Live>,
}

/// The newest frame of a live camera and the reader's state.
#[derive(Default)]
struct LiveSlot {
    frame: Option<(f64, image::RgbImage)>,
    /// Why the camera stopped (ffmpeg's last words), once it has.
    ended: Option<String>,
    /// Frames that arrived while an older one was still waiting, dropped.
    skipped: u64,
}

struct Live {
    slot: Arc<(Mutex<LiveSlot>, Condvar)>,
    child: Mutex<Child>,
}

impl std::fmt::Debug for Video {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Video")
            .field("path", &self.path)
            .field("size", &(self.width, self.height))
            .field("frames", &self.timestamps.len())
            .finish()
    }
}

/// `ffprobe`'s CSV lines of `entries` (e.g. `stream=width,height`) of the first video stream.
fn probe_video_stream(path: &Path, entries: &str) -> Result<String, VideoError> {
    let fail = |message: String| VideoError {
        path: path.to_path_buf(),
        message,
    };
    let out = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-show_entries",
            entries,
        ])
        .args(["-of", "csv=p=0"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| {
            fail(format!(
                "cannot run `ffprobe` ({e}): videos are decoded by FFmpeg; install it (Debian: \
                 `apt-get install ffmpeg`)"
            ))
        })?;
    if !out.status.success() {
        return Err(fail(format!(
            "ffprobe failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    String::from_utf8(out.stdout).map_err(|_| fail("ffprobe printed non-UTF-8".into()))
}

impl Video {
    /// Probes `path`: the first video stream's size and frame timestamps.
    pub fn open(path: &Path) -> Result<Self, VideoError> {
        let fail = |message: String| VideoError {
            path: path.to_path_buf(),
            message,
        };
        if !path.is_file() {
            return Err(fail("no such file".into()));
        }
        let size = probe_video_stream(path, "stream=width,height")?;
        let (w, h) = size
            .trim()
            .split_once(',')
            .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.trim().parse::<u32>().ok()?)))
            .ok_or_else(|| fail(format!("no video stream (ffprobe: `{}`)", size.trim())))?;
        let pts = probe_video_stream(path, "packet=pts_time")?;
        let mut timestamps = Vec::new();
        for (i, line) in pts.lines().enumerate() {
            let line = line.trim().trim_end_matches(',');
            if line.is_empty() || line == "N/A" {
                return Err(fail(format!(
                    "packet {i} has no presentation time; remux the video (e.g. `ffmpeg -i IN \
                     -c copy OUT.mkv`)"
                )));
            }
            let t: f64 = line
                .parse()
                .map_err(|_| fail(format!("packet {i}: bad time `{line}`")))?;
            timestamps.push(t);
        }
        timestamps.sort_by(f64::total_cmp);
        if timestamps.is_empty() {
            return Err(fail("the video stream has no frames".into()));
        }
        Ok(Self {
            path: path.to_path_buf(),
            width: w,
            height: h,
            timestamps,
            decoder: Mutex::new(Decoder::default()),
            cache_frames: CACHE_FRAMES,
            live: None,
        })
    }

    /// A live V4L2 camera at `device` delivering `width`×`height` frames.
    pub fn open_camera(device: &Path, width: u32, height: u32) -> Result<Self, VideoError> {
        let size = format!("{width}x{height}");
        let dev = device.to_string_lossy().into_owned();
        Self::open_live(
            device,
            &["-f", "v4l2", "-video_size", &size, "-i", &dev],
            width,
            height,
        )
    }

    /// A live source read by `ffmpeg <input_args> … -pix_fmt rgb24 -` (a camera; the tests use a
    /// file read at its frame rate, `-re -i FILE`), scaled to `width`×`height` if it differs.
    pub fn open_live(
        label: &Path,
        input_args: &[&str],
        width: u32,
        height: u32,
    ) -> Result<Self, VideoError> {
        let scale = format!("scale={width}:{height}");
        let input: Vec<&OsStr> = input_args.iter().map(OsStr::new).collect();
        let mut child = spawn_ffmpeg(label, &input, &["-vf", &scale], Stdio::piped())?;
        let mut out = child.stdout.take().expect("piped");
        let mut err = child.stderr.take().expect("piped");
        let slot: Arc<(Mutex<LiveSlot>, Condvar)> = Arc::default();
        let reader = slot.clone();
        let frame_bytes = width as usize * height as usize * 3;
        std::thread::spawn(move || {
            let end = loop {
                let mut buf = vec![0u8; frame_bytes];
                if let Err(e) = out.read_exact(&mut buf) {
                    let mut said = String::new();
                    let _ = err.read_to_string(&mut said);
                    let said = said.trim();
                    break if said.is_empty() {
                        format!("the camera stream ended ({e})")
                    } else {
                        format!("ffmpeg: {said}")
                    };
                }
                let t = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64());
                let img = image::RgbImage::from_raw(width, height, buf).expect("sized above");
                let (lock, cv) = &*reader;
                let Ok(mut s) = lock.lock() else { return };
                if s.frame.replace((t, img)).is_some() {
                    s.skipped += 1;
                }
                cv.notify_all();
            };
            let (lock, cv) = &*reader;
            if let Ok(mut s) = lock.lock() {
                s.ended = Some(end);
                cv.notify_all();
            }
        });
        Ok(Self {
            path: label.to_path_buf(),
            width,
            height,
            timestamps: Vec::new(),
            decoder: Mutex::new(Decoder::default()),
            cache_frames: CACHE_FRAMES,
            live: Some(Live {
                slot,
                child: Mutex::new(child),
            }),
        })
    }

    /// Whether this is a live camera (frames come from [`Video::next_live`]).
    pub fn is_live(&self) -> bool {
        self.live.is_some()
    }

    /// Frames a live camera delivered while the previous one was still waiting (dropped).
    pub fn live_skipped(&self) -> u64 {
        self.live
            .as_ref()
            .and_then(|l| l.slot.0.lock().ok().map(|s| s.skipped))
            .unwrap_or(0)
    }

    /// Waits for a live camera's next frame: `(index, host time in s)`, `Ok(None)` once the
    /// camera has stopped after at least one frame.
    pub fn next_live(&self) -> Result<Option<(usize, f64)>, VideoError> {
        let fail = |message: String| VideoError {
            path: self.path.clone(),
            message,
        };
        let live = self
            .live
            .as_ref()
            .ok_or_else(|| fail("not a live camera".into()))?;
        let (lock, cv) = &*live.slot;
        let mut s = lock
            .lock()
            .map_err(|_| fail("camera reader poisoned".into()))?;
        let decoder = || {
            self.decoder
                .lock()
                .map_err(|_| fail("decoder poisoned".into()))
        };
        let (t, img) = loop {
            if let Some(f) = s.frame.take() {
                break f;
            }
            if let Some(end) = &s.ended {
                return if decoder()?.next == 0 {
                    Err(fail(format!("the camera delivered no frame: {end}")))
                } else {
                    Ok(None)
                };
            }
            s = cv
                .wait(s)
                .map_err(|_| fail("camera reader poisoned".into()))?;
        };
        drop(s);
        let mut d = decoder()?;
        let index = d.next;
        d.keep(img, self.cache_frames);
        Ok(Some((index, t)))
    }

    /// How many times a frame older than the cache made the decoder start again.
    pub fn decoder_restarts(&self) -> usize {
        self.decoder.lock().map_or(0, |d| d.restarts)
    }

    fn spawn(&self) -> Result<(Child, ChildStdout), VideoError> {
        let input = [OsStr::new("-i"), self.path.as_os_str()];
        let mut child = spawn_ffmpeg(
            &self.path,
            &input,
            &["-fps_mode", "passthrough"],
            Stdio::inherit(),
        )?;
        let out = child.stdout.take().expect("piped");
        Ok((child, out))
    }

    /// Frame `index` as RGB.
    pub fn frame(&self, index: usize) -> Result<Arc<image::RgbImage>, VideoError> {
        let fail = |message: String| VideoError {
            path: self.path.clone(),
            message,
        };
        if self.live.is_some() {
            let d = self
                .decoder
                .lock()
                .map_err(|_| fail("decoder poisoned".into()))?;
            return d.cached(index).ok_or_else(|| {
                fail(format!(
                    "live frame {index} is no longer held (only the last {} are)",
                    self.cache_frames
                ))
            });
        }
        if index >= self.timestamps.len() {
            return Err(fail(format!("frame {index} of {}", self.timestamps.len())));
        }
        let mut d = self
            .decoder
            .lock()
            .map_err(|_| fail("decoder poisoned".into()))?;
        if let Some(img) = d.cached(index) {
            return Ok(img);
        }
        if index < d.next || d.child.is_none() {
            if let Some((mut c, _)) = d.child.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
            if d.next > 0 {
                d.restarts += 1;
                if d.restarts == 1 {
                    tracing::warn!(
                        video = %self.path.display(),
                        frame = index,
                        "a frame older than the decoder's cache was asked for: decoding again \
                         from the start"
                    );
                }
            }
            d.child = Some(self.spawn()?);
            d.next = 0;
            d.cache.clear();
        }
        let frame_bytes = self.width as usize * self.height as usize * 3;
        while d.next <= index {
            let mut buf = vec![0u8; frame_bytes];
            let (_, out) = d.child.as_mut().expect("spawned above");
            out.read_exact(&mut buf).map_err(|e| {
                fail(format!(
                    "ffmpeg ended at frame {} of {} ({e}); the file may be damaged",
                    d.next,
                    self.timestamps.len()
                ))
            })?;
            let img = image::RgbImage::from_raw(self.width, self.height, buf).expect("sized above");
            d.keep(img, self.cache_frames);
        }
        Ok(d.cache.back().expect("just decoded").1.clone())
    }
}

impl Drop for Video {
    fn drop(&mut self) {
        if let Some(live) = &self.live
            && let Ok(mut c) = live.child.lock()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
        if let Ok(d) = self.decoder.get_mut()
            && let Some((mut c, _)) = d.child.take()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Test helpers shared with the integration tests: FFmpeg's presence, TUM frames made into a
/// video by the `ffmpeg` program, and FFmpeg's own decoding of a still image.
pub mod testing {
    use std::path::{Path, PathBuf};
    use std::process::Command;

    /// Whether `ffmpeg` and `ffprobe` run; when not, tests skip unless `LOOPD_REQUIRE_FFMPEG=1`.
    pub fn ffmpeg_available() -> bool {
        let ok = ["ffmpeg", "ffprobe"].iter().all(|t| {
            Command::new(t)
                .arg("-version")
                .output()
                .is_ok_and(|o| o.status.success())
        });
        if !ok {
            assert!(
                std::env::var("LOOPD_REQUIRE_FFMPEG").as_deref() != Ok("1"),
                "ffmpeg/ffprobe not found (tools/setup.sh installs Debian's ffmpeg)"
            );
            eprintln!("skipped: ffmpeg/ffprobe not found");
        }
        ok
    }

    /// Writes `images` (in order) as a video at `fps` with the codec arguments given (for
    /// example `["-c:v", "ffv1", "-pix_fmt", "bgr0"]`), by FFmpeg's concat demuxer.
    pub fn make_video(images: &[PathBuf], fps: u32, codec: &[&str], out: &Path) {
        let list = out.with_extension("txt");
        let text: String = images
            .iter()
            .map(|p| format!("file '{}'\n", p.display()))
            .collect();
        std::fs::write(&list, text).unwrap();
        let st = Command::new("ffmpeg")
            .args([
                "-hide_banner",
                "-loglevel",
                "error",
                "-y",
                "-f",
                "concat",
                "-safe",
                "0",
            ])
            .args(["-r", &fps.to_string(), "-i"])
            .arg(&list)
            .args(codec)
            .arg(out)
            .status()
            .unwrap();
        assert!(st.success(), "ffmpeg could not write {}", out.display());
    }

    /// FFmpeg's RGB decoding of one image file.
    pub fn ffmpeg_rgb(image: &Path) -> Vec<u8> {
        let o = Command::new("ffmpeg")
            .args(["-hide_banner", "-loglevel", "error", "-i"])
            .arg(image)
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .output()
            .unwrap();
        assert!(o.status.success());
        o.stdout
    }

    /// The presentation times of a video's decoded frames, as ffprobe reports them.
    pub fn ffprobe_frame_times(video: &Path) -> Vec<f64> {
        let o = Command::new("ffprobe")
            .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
            .args(["frame=best_effort_timestamp_time", "-of", "csv=p=0"])
            .arg(video)
            .output()
            .unwrap();
        String::from_utf8(o.stdout)
            .unwrap()
            .lines()
            .map(|l| l.trim().trim_end_matches(',').parse().unwrap())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::testing::*;
    use super::*;
    use crate::dataset::tests::shared_data;

    fn tum_images(n: usize) -> Vec<PathBuf> {
        let root = shared_data().join("tum_fr1_rpy");
        crate::dataset::open(&root, None).unwrap().frames[..n]
            .iter()
            .map(|f| f.image_path().unwrap().to_path_buf())
            .collect()
    }

    #[test]
    fn a_lossless_video_reads_back_frame_exact_with_the_containers_times() {
        if !ffmpeg_available() {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let images = tum_images(30);
        let mkv = dir.path().join("fr1.mkv");
        make_video(&images, 30, &["-c:v", "ffv1", "-pix_fmt", "bgr0"], &mkv);
        let calib = shared_data().join("tum_fr1_rpy/camera.txt");
        let ds = crate::dataset::open(&mkv, Some(&calib)).unwrap();
        assert_eq!(ds.kind, crate::dataset::DatasetKind::Video);
        let times: Vec<f64> = ds.frames.iter().map(|f| f.timestamp_s).collect();
        assert_eq!(times, ffprobe_frame_times(&mkv));
        let v = ds.video.as_ref().unwrap();
        // In order, then out of order within the cache: every frame is FFmpeg's decoding of its
        // JPEG (no frame dropped, duplicated or shifted).
        let mut order: Vec<usize> = (0..30).collect();
        order.extend([29, 3, 17, 0]);
        for i in order {
            let img = ds.load_image(&ds.frames[i]).unwrap().into_rgb8();
            assert!(img.as_raw() == &ffmpeg_rgb(&images[i]), "frame {i}");
        }
        assert_eq!(v.decoder_restarts(), 0);
        // A frame older than the cache restarts the decoder and is still exact.
        let mut small = Video::open(&mkv).unwrap();
        small.cache_frames = 4;
        assert_eq!(small.frame(20).unwrap().as_raw(), &ffmpeg_rgb(&images[20]));
        assert_eq!(small.frame(2).unwrap().as_raw(), &ffmpeg_rgb(&images[2]));
        assert_eq!(small.decoder_restarts(), 1);
        // Frames go out as PNG, pixel for pixel.
        let png = ds.encoded_image(&ds.frames[5]).unwrap();
        let back = image::load_from_memory(&png).unwrap().into_rgb8();
        assert!(back.as_raw() == &ffmpeg_rgb(&images[5]));
    }

    /// A live source standing in for a camera: the first `n` fr1_rpy frames as a lossless video
    /// read at its frame rate (`ffmpeg -re`), and FFmpeg's decoding of each source frame.
    fn live_stand_in(n: usize) -> (tempfile::TempDir, Video, Vec<Vec<u8>>) {
        let dir = tempfile::tempdir().unwrap();
        let images = tum_images(n);
        let mkv = dir.path().join("live.mkv");
        make_video(&images, 30, &["-c:v", "ffv1", "-pix_fmt", "bgr0"], &mkv);
        let reference = images.iter().map(|p| ffmpeg_rgb(p)).collect();
        let m = mkv.to_str().unwrap();
        let v = Video::open_live(&mkv, &["-re", "-i", m], 640, 480).unwrap();
        (dir, v, reference)
    }

    #[test]
    fn a_live_source_delivers_the_newest_frames_in_order_with_host_times() {
        if !ffmpeg_available() {
            return;
        }
        let (_dir, v, reference) = live_stand_in(45);
        let (mut last_source, mut last_t, mut got) = (None::<usize>, 0.0, 0usize);
        while let Some((i, t)) = v.next_live().unwrap() {
            assert_eq!(i, got, "indices count the frames handed out");
            got += 1;
            assert!(t > last_t, "host times increase");
            last_t = t;
            let img = v.frame(i).unwrap();
            let source = reference
                .iter()
                .position(|r| r == img.as_raw())
                .expect("every live frame is one of the source frames, exactly");
            assert!(
                last_source.is_none_or(|s| source > s),
                "frames come in order"
            );
            last_source = Some(source);
            if got % 3 == 0 {
                // A slow consumer: the frames that arrive meanwhile are skipped, not queued.
                std::thread::sleep(std::time::Duration::from_millis(120));
            }
        }
        assert_eq!(
            got as u64 + v.live_skipped(),
            45,
            "every frame delivered or counted as skipped"
        );
        assert!(v.live_skipped() > 0);
        assert_eq!(last_source, Some(44), "the newest frame is never lost");
        // A source that cannot start says so.
        let bad = Video::open_live(Path::new("x"), &["-i", "/nonexistent.mkv"], 640, 480).unwrap();
        let e = bad.next_live().unwrap_err().to_string();
        assert!(e.contains("no frame") && e.contains("nonexistent"), "{e}");
    }

    #[test]
    fn the_odometry_runs_on_a_live_source_and_sends_its_frames_pixels() {
        if !ffmpeg_available() {
            return;
        }
        let (_dir, source, reference) = live_stand_in(60);
        let calib = crate::dataset::tests::shared_data().join("tum_fr1_rpy/camera.txt");
        let camera = crate::dataset::calib::read_calibration_file(&calib).unwrap();
        let ds = crate::dataset::live_dataset(source, camera, Some(40)).unwrap();
        assert_eq!(ds.kind, crate::dataset::DatasetKind::Camera);
        let mut runner =
            crate::vo::VoRunner::new(ds, crate::vo::config::VoConfig::default()).unwrap();
        let mut steps = 0;
        let mut sent = Vec::new();
        while runner.step().unwrap().is_some() {
            steps += 1;
            sent.extend(runner.take_stable_keyframes().unwrap());
        }
        runner.finish();
        sent.extend(runner.take_stable_keyframes().unwrap());
        let frames = &runner.dataset.frames;
        assert!(
            steps <= 40 && steps == frames.len(),
            "{steps} steps, {} frames",
            frames.len()
        );
        assert!(
            frames
                .windows(2)
                .all(|w| w[1].timestamp_s > w[0].timestamp_s)
        );
        assert_eq!(runner.trajectory().len(), steps);
        assert!(!sent.is_empty());
        // Each keyframe sent is one of the source frames, pixel for pixel (PNG).
        for k in &sent {
            let img = image::load_from_memory(&k.image).unwrap().into_rgb8();
            assert!(
                reference.iter().any(|r| r == img.as_raw()),
                "keyframe {}",
                k.frame_index
            );
        }
    }

    #[test]
    fn videos_without_calibration_and_missing_cameras_are_clear_errors() {
        let e = crate::dataset::open(Path::new("/dev/video97"), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no such V4L2 camera"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let mp4 = dir.path().join("x.mp4");
        std::fs::write(&mp4, b"not a video").unwrap();
        let e = crate::dataset::open(&mp4, None).unwrap_err().to_string();
        assert!(e.contains("--calib"), "{e}");
        if ffmpeg_available() {
            let calib = shared_data().join("tum_fr1_rpy/camera.txt");
            let e = crate::dataset::open(&mp4, Some(&calib))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("ffprobe failed") || e.contains("no video stream"),
                "{e}"
            );
        }
    }
}
