//! Video files (`mp4`, `mkv`, `avi`, `mov`, `webm`, `m4v`) as datasets, decoded by the `ffmpeg`
//! program (a subprocess: Debian's `ffmpeg` package; no libav binding to build), probed by
//! `ffprobe`.
//!
//! Timestamps are the container's: the first video stream's packet presentation times
//! (`ffprobe -show_entries packet=pts_time`, sorted into presentation order), in seconds. Frames
//! are decoded in order by one long-lived `ffmpeg -fps_mode passthrough … -pix_fmt rgb24 -`
//! (no frame dropped or duplicated) into a cache of the last [`CACHE_FRAMES`] frames; a frame
//! older than the cache restarts the decoder from the start. The intrinsics come from `--calib`.

use std::collections::VecDeque;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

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

struct Decoder {
    child: Option<(Child, ChildStdout)>,
    /// Index of the next frame the running decoder will output.
    next: usize,
    cache: VecDeque<(usize, Arc<image::RgbImage>)>,
    restarts: usize,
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

fn run_tool(path: &Path, tool: &str, args: &[&str]) -> Result<String, VideoError> {
    let fail = |message: String| VideoError {
        path: path.to_path_buf(),
        message,
    };
    let out = Command::new(tool)
        .args(args)
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| {
            fail(format!(
                "cannot run `{tool}` ({e}): videos are decoded by FFmpeg; install it (Debian: \
                 `apt-get install ffmpeg`)"
            ))
        })?;
    if !out.status.success() {
        return Err(fail(format!(
            "{tool} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    String::from_utf8(out.stdout).map_err(|_| fail(format!("{tool} printed non-UTF-8")))
}

/// `ffprobe`'s CSV lines of `entries` (e.g. `stream=width,height`) of the first video stream.
fn probe_video_stream(path: &Path, entries: &str) -> Result<String, VideoError> {
    run_tool(
        path,
        "ffprobe",
        &[
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-show_entries",
            entries,
            "-of",
            "csv=p=0",
        ],
    )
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
            decoder: Mutex::new(Decoder {
                child: None,
                next: 0,
                cache: VecDeque::new(),
                restarts: 0,
            }),
            cache_frames: CACHE_FRAMES,
        })
    }

    /// How many times a frame older than the cache made the decoder start again.
    pub fn decoder_restarts(&self) -> usize {
        self.decoder.lock().map_or(0, |d| d.restarts)
    }

    fn spawn(&self) -> Result<(Child, ChildStdout), VideoError> {
        let mut child = Command::new("ffmpeg")
            .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-i"])
            .arg(&self.path)
            .args([
                "-map",
                "0:v:0",
                "-fps_mode",
                "passthrough",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "rgb24",
                "-",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| VideoError {
                path: self.path.clone(),
                message: format!(
                    "cannot run ffmpeg ({e}); install it (Debian: `apt-get install ffmpeg`)"
                ),
            })?;
        let out = child.stdout.take().expect("piped");
        Ok((child, out))
    }

    /// Frame `index` as RGB.
    pub fn frame(&self, index: usize) -> Result<Arc<image::RgbImage>, VideoError> {
        let fail = |message: String| VideoError {
            path: self.path.clone(),
            message,
        };
        if index >= self.timestamps.len() {
            return Err(fail(format!("frame {index} of {}", self.timestamps.len())));
        }
        let mut d = self
            .decoder
            .lock()
            .map_err(|_| fail("decoder poisoned".into()))?;
        if let Some((_, img)) = d.cache.iter().find(|(i, _)| *i == index) {
            return Ok(img.clone());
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
            let img = Arc::new(
                image::RgbImage::from_raw(self.width, self.height, buf).expect("sized above"),
            );
            let n = d.next;
            d.cache.push_back((n, img));
            if d.cache.len() > self.cache_frames {
                d.cache.pop_front();
            }
            d.next += 1;
        }
        Ok(d.cache.back().expect("just decoded").1.clone())
    }
}

impl Drop for Video {
    fn drop(&mut self) {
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
