//! Choosing a bag's topics (image, camera info, poses, depth) and reading what a dataset needs
//! from them: frame stamps, the calibration, a pose track.
//!
//! Auto-detection, when a topic is not named:
//! - **image**: the `Image` / `CompressedImage` topics whose name does not contain `depth`; one
//!   is taken, several are an error that lists them.
//! - **camera info**: `<namespace>/camera_info` next to the image topic (image_transport's
//!   layout: `/cam/image_raw` and `/cam/image_raw/compressed` both pair with `/cam/camera_info`),
//!   else the bag's only `CameraInfo` topic.
//! - **poses** (only when asked for): the bag's only `PoseStamped` or `Odometry` topic.
//! - **depth** (only when asked for): the only `Image` topic with `depth` in its name.

use nalgebra::Isometry3;

use super::msgs::{self, Encoding, StampedTransform};
use super::{Bag, MessageKind, MessageRef, TopicInfo};
use crate::dataset::CameraCalibration;

/// Which topics to read; `None` = detect.
#[derive(Debug, Clone, Default)]
pub struct TopicChoice {
    pub image: Option<String>,
    pub camera_info: Option<String>,
    /// A `PoseStamped`, `Odometry` or `/tf`-like topic (then `tf_frames` names the two frames).
    pub pose: Option<String>,
    /// `(parent, child)`: poses = parent_from_child through the transforms of `pose` (default
    /// `/tf`) and `/tf_static`.
    pub tf_frames: Option<(String, String)>,
    pub depth: Option<String>,
}

/// An image frame of the bag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BagFrame {
    /// `header.stamp`, seconds (see [`msgs::Header::seconds`]).
    pub timestamp_s: f64,
    pub stamp: (i64, u32),
    pub at: MessageRef,
}

fn fail(bag: &Bag, message: impl Into<String>) -> super::BagError {
    super::BagError {
        path: bag.path.clone(),
        message: message.into(),
    }
}

fn list(topics: &[&TopicInfo]) -> String {
    topics
        .iter()
        .map(|t| format!("{} ({})", t.name, t.type_name))
        .collect::<Vec<_>>()
        .join(", ")
}

fn named(
    bag: &Bag,
    name: &str,
    kinds: &[MessageKind],
    what: &str,
) -> Result<usize, super::BagError> {
    let i = bag.topic(name).ok_or_else(|| {
        fail(
            bag,
            format!(
                "no topic {name}; `loopd-client topics {}` lists what is there",
                bag.path.display()
            ),
        )
    })?;
    let t = &bag.topics[i];
    if !kinds.contains(&t.kind) {
        return Err(fail(
            bag,
            format!("{name} is a {}, not {what}", t.type_name),
        ));
    }
    if t.encoding.is_none() {
        return Err(fail(
            bag,
            format!(
                "{name} is serialised as `{}`; loopd-client reads ros1 and cdr messages",
                t.encoding_name
            ),
        ));
    }
    Ok(i)
}

/// The image topic.
pub fn image_topic(bag: &Bag, choice: &TopicChoice) -> Result<usize, super::BagError> {
    let kinds = [MessageKind::Image, MessageKind::CompressedImage];
    if let Some(name) = &choice.image {
        return named(bag, name, &kinds, "an image topic");
    }
    let candidates = bag
        .topics
        .iter()
        .filter(|t| kinds.contains(&t.kind) && !t.name.contains("depth") && t.count > 0)
        .collect();
    only_one(
        bag,
        candidates,
        &kinds,
        "an image topic",
        "image topics",
        "--image-topic",
    )?
    .ok_or_else(|| {
        fail(
            bag,
            "no sensor_msgs/Image or CompressedImage topic with messages",
        )
    })
}

/// The only topic of `candidates` (checked by [`named`] as `what`), `None` when there is none;
/// several are an error that lists them and names the `flag` that chooses.
fn only_one(
    bag: &Bag,
    candidates: Vec<&TopicInfo>,
    kinds: &[MessageKind],
    what: &str,
    plural: &str,
    flag: &str,
) -> Result<Option<usize>, super::BagError> {
    match candidates.as_slice() {
        [one] => named(bag, &one.name, kinds, what).map(Some),
        [] => Ok(None),
        many => Err(fail(
            bag,
            format!("several {plural}: {}; choose one with {flag}", list(many)),
        )),
    }
}

/// The camera-info topic for `image`, `None` when the bag has none.
pub fn camera_info_topic(
    bag: &Bag,
    choice: &TopicChoice,
    image: usize,
) -> Result<Option<usize>, super::BagError> {
    let kinds = [MessageKind::CameraInfo];
    if let Some(name) = &choice.camera_info {
        return named(bag, name, &kinds, "a sensor_msgs/CameraInfo topic").map(Some);
    }
    let mut base = bag.topics[image].name.as_str();
    if bag.topics[image].kind == MessageKind::CompressedImage {
        base = base.strip_suffix("/compressed").unwrap_or(base);
    }
    let ns = base.rsplit_once('/').map_or("", |(ns, _)| ns);
    let sibling = format!("{ns}/camera_info");
    if bag.topic(&sibling).is_some() {
        return named(bag, &sibling, &kinds, "a sensor_msgs/CameraInfo topic").map(Some);
    }
    let all = bag
        .topics
        .iter()
        .filter(|t| t.kind == MessageKind::CameraInfo)
        .collect();
    only_one(
        bag,
        all,
        &kinds,
        "a camera info topic",
        &format!("camera info topics and none at {sibling}"),
        "--camera-info-topic",
    )
}

/// The image topic's frames, by header stamp, in stamp order.
pub fn frames(bag: &Bag, image: usize) -> Result<Vec<BagFrame>, super::BagError> {
    let mut out = Vec::new();
    for e in bag.entries_of(image) {
        let h = match &e.header {
            Some(Ok(h)) => h,
            Some(Err(m)) => {
                return Err(fail(
                    bag,
                    format!(
                        "{}: message logged at {} ns: {m}",
                        bag.topics[image].name, e.log_time_ns
                    ),
                ));
            }
            None => continue,
        };
        out.push(BagFrame {
            timestamp_s: h.seconds(),
            stamp: (h.sec, h.nanosec),
            at: e.at,
        });
    }
    out.sort_by_key(|f| f.stamp);
    Ok(out)
}

/// The first camera info message as a calibration (pinhole with plumb_bob / radial-tangential
/// distortion, the model loopd uses).
pub fn calibration(bag: &Bag, topic: usize) -> Result<CameraCalibration, super::BagError> {
    let t = &bag.topics[topic];
    let enc = t.encoding.expect("checked by named()");
    let first = bag
        .entries_of(topic)
        .find_map(|e| e.payload.as_ref())
        .ok_or_else(|| fail(bag, format!("{} has no messages", t.name)))?;
    let info = msgs::camera_info(enc, first).map_err(|e| fail(bag, format!("{}: {e}", t.name)))?;
    camera_from_info(&info).map_err(|m| fail(bag, format!("{}: {m}", t.name)))
}

/// `sensor_msgs/CameraInfo` → loopd's camera: K = [fx 0 cx; 0 fy cy; 0 0 1], D = k1 k2 p1 p2 [k3].
pub fn camera_from_info(info: &msgs::CameraInfo) -> Result<CameraCalibration, String> {
    let k = info.k;
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(format!(
            "K = {k:?} has skew or is not [fx 0 cx; 0 fy cy; 0 0 1]; loopd's camera has no skew"
        ));
    }
    let model = info.distortion_model.as_str();
    let distortion = match model {
        "plumb_bob" | "radtan" | "" => {
            let d = &info.d;
            if d.iter().all(|v| *v == 0.0) {
                Vec::new()
            } else if matches!(d.len(), 4 | 5) {
                d.clone()
            } else {
                return Err(format!(
                    "plumb_bob with {} coefficients; expected 4 or 5 (k1 k2 p1 p2 [k3])",
                    d.len()
                ));
            }
        }
        "rational_polynomial" if info.d.iter().skip(5).all(|v| *v == 0.0) => {
            info.d.iter().take(5).copied().collect()
        }
        other => {
            return Err(format!(
                "distortion model `{other}` is not supported (loopd's camera is pinhole with \
                 k1 k2 p1 p2 k3); rectify the images or pass --calib"
            ));
        }
    };
    Ok(CameraCalibration {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        distortion,
        width: info.width,
        height: info.height,
    })
}

/// The pose topic (named or detected), `None` when none is named and the bag has not exactly one.
pub fn pose_topic(bag: &Bag, choice: &TopicChoice) -> Result<Option<usize>, super::BagError> {
    let kinds = [
        MessageKind::PoseStamped,
        MessageKind::Odometry,
        MessageKind::Tf,
    ];
    if let Some(name) = &choice.pose {
        return named(
            bag,
            name,
            &kinds,
            "a PoseStamped, Odometry or TFMessage topic",
        )
        .map(Some);
    }
    if choice.tf_frames.is_some() {
        return named(bag, "/tf", &[MessageKind::Tf], "a TFMessage topic").map(Some);
    }
    let all: Vec<&TopicInfo> = bag
        .topics
        .iter()
        .filter(|t| matches!(t.kind, MessageKind::PoseStamped | MessageKind::Odometry))
        .collect();
    match all.as_slice() {
        [one] => named(bag, &one.name, &kinds, "a pose topic").map(Some),
        _ => Ok(None),
    }
}

/// A pose track `(stamp seconds, world_from_camera)` from a pose topic, sorted by stamp.
///
/// `PoseStamped` and `Odometry` give `header.frame_id ← camera` directly. A `TFMessage` topic
/// needs `tf_frames = (world, camera)`: the chain of transforms from `camera` up to `world`
/// through this topic and `/tf_static`, evaluated at the stamps of the chain's first dynamic
/// transform (each other dynamic one at its nearest stamp).
pub fn poses(
    bag: &Bag,
    topic: usize,
    tf_frames: Option<&(String, String)>,
) -> Result<Vec<(f64, Isometry3<f64>)>, super::BagError> {
    let t = &bag.topics[topic];
    let enc = t.encoding.expect("checked by named()");
    let decode_err = |e: msgs::DecodeError| fail(bag, format!("{}: {e}", t.name));
    let mut out = Vec::new();
    match t.kind {
        MessageKind::PoseStamped => {
            for p in bag.entries_of(topic).filter_map(|e| e.payload.as_ref()) {
                let (h, pose) = msgs::pose_stamped(enc, p).map_err(decode_err)?;
                out.push((h.seconds(), pose));
            }
        }
        MessageKind::Odometry => {
            for p in bag.entries_of(topic).filter_map(|e| e.payload.as_ref()) {
                let o = msgs::odometry(enc, p).map_err(decode_err)?;
                out.push((o.header.seconds(), o.parent_from_child));
            }
        }
        MessageKind::Tf => {
            let (world, camera) = tf_frames.ok_or_else(|| {
                fail(
                    bag,
                    format!(
                        "{} is a transform topic: name the two frames with --tf-frames WORLD,CAMERA",
                        t.name
                    ),
                )
            })?;
            let mut dynamic = Vec::new();
            for p in bag.entries_of(topic).filter_map(|e| e.payload.as_ref()) {
                dynamic.extend(msgs::tf_message(enc, p).map_err(decode_err)?);
            }
            let mut fixed = Vec::new();
            if let Some(s) = bag.topic("/tf_static").filter(|&s| s != topic) {
                let st = &bag.topics[s];
                if let (Some(senc), MessageKind::Tf) = (st.encoding, st.kind) {
                    for p in bag.entries_of(s).filter_map(|e| e.payload.as_ref()) {
                        fixed.extend(
                            msgs::tf_message(senc, p)
                                .map_err(|e| fail(bag, format!("/tf_static: {e}")))?,
                        );
                    }
                }
            }
            out = tf_chain(&dynamic, &fixed, world, camera).map_err(|m| fail(bag, m))?;
        }
        _ => unreachable!("named() checked the kind"),
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

/// `world_from_camera` over time through a chain of transforms (see [`poses`]).
pub fn tf_chain(
    dynamic: &[StampedTransform],
    fixed: &[StampedTransform],
    world: &str,
    camera: &str,
) -> Result<Vec<(f64, Isometry3<f64>)>, String> {
    // Walk up from the camera: each frame has one parent in a tf tree.
    enum Link {
        Static(Isometry3<f64>),
        /// (stamp seconds, parent_from_child), sorted.
        Dynamic(Vec<(f64, Isometry3<f64>)>),
    }
    let mut chain: Vec<Link> = Vec::new();
    let mut frame = camera.to_string();
    let strip = |s: &str| s.trim_start_matches('/').to_string();
    let world = strip(world);
    frame = strip(&frame);
    let mut seen = vec![frame.clone()];
    while frame != world {
        if let Some(s) = fixed.iter().find(|t| strip(&t.child_frame_id) == frame) {
            chain.push(Link::Static(s.parent_from_child));
            frame = strip(&s.header.frame_id);
        } else {
            let mut samples: Vec<(f64, Isometry3<f64>)> = dynamic
                .iter()
                .filter(|t| strip(&t.child_frame_id) == frame)
                .map(|t| (t.header.seconds(), t.parent_from_child))
                .collect();
            let Some(parent) = dynamic
                .iter()
                .find(|t| strip(&t.child_frame_id) == frame)
                .map(|t| strip(&t.header.frame_id))
            else {
                return Err(format!(
                    "no transform has child frame `{frame}` (walking up from `{camera}` to \
                     `{world}`); check --tf-frames against the bag's /tf"
                ));
            };
            samples.sort_by(|a, b| a.0.total_cmp(&b.0));
            chain.push(Link::Dynamic(samples));
            frame = parent;
        }
        if seen.contains(&frame) {
            return Err(format!("the transforms from `{camera}` loop at `{frame}`"));
        }
        seen.push(frame.clone());
    }
    let Some(times) = chain.iter().find_map(|l| match l {
        Link::Dynamic(s) => Some(s.iter().map(|(t, _)| *t).collect::<Vec<_>>()),
        Link::Static(_) => None,
    }) else {
        return Err(format!(
            "`{world}` ← `{camera}` is static (only /tf_static): no motion to stream"
        ));
    };
    let nearest = |s: &[(f64, Isometry3<f64>)], t: f64| {
        crate::dataset::nearest_in_time(s, t, f64::INFINITY, |(u, _)| *u)
            .map(|(_, p)| *p)
            .expect("dynamic links have samples")
    };
    Ok(times
        .into_iter()
        .map(|t| {
            // world_from_camera = Π parent_from_child, world-side first.
            let pose = chain.iter().rev().fold(Isometry3::identity(), |acc, l| {
                acc * match l {
                    Link::Static(p) => *p,
                    Link::Dynamic(s) => nearest(s, t),
                }
            });
            (t, pose)
        })
        .collect())
}

/// The depth topic when asked for: named, or the only `Image` topic with `depth` in its name.
pub fn depth_topic(bag: &Bag, choice: &TopicChoice) -> Result<usize, super::BagError> {
    let kinds = [MessageKind::Image];
    if let Some(name) = &choice.depth {
        return named(bag, name, &kinds, "a sensor_msgs/Image depth topic");
    }
    let all = bag
        .topics
        .iter()
        .filter(|t| t.kind == MessageKind::Image && t.name.contains("depth"))
        .collect();
    only_one(
        bag,
        all,
        &kinds,
        "a depth topic",
        "depth topics",
        "--depth-topic",
    )?
    .ok_or_else(|| {
        fail(
            bag,
            "no Image topic with `depth` in its name; pass --depth-topic",
        )
    })
}

/// Whether a topic holds ROS 1 or CDR messages (for decoding its payloads).
pub fn encoding(bag: &Bag, topic: usize) -> Encoding {
    bag.topics[topic].encoding.expect("checked by named()")
}
