//! Entry points of the fuzz targets (`fuzz/`, cargo-fuzz): each feeds untrusted bytes through the
//! decoder and validation the server runs on them, and must return (an error is fine) without a
//! panic, a hang or an unbounded allocation. `tests/it/fuzz_corpus.rs` replays the committed
//! corpora through the same functions on every test run.

use prost::Message;

use crate::domain::Intrinsics;

/// Intrinsics of a 64×48 session: small, so that corpus images decode quickly.
fn session() -> Intrinsics {
    Intrinsics::pinhole(50.0, 50.0, 32.0, 24.0, 64, 48)
}

/// A `Keyframe` message as gRPC delivers it: protobuf decoding, conversion, validation.
pub fn keyframe_message(data: &[u8]) {
    if let Ok(k) = loopd_proto::v1::Keyframe::decode(data)
        && let Ok(kf) = crate::api::grpc::convert::keyframe(k)
    {
        let _ = crate::validate::keyframe(&kf, &session());
    }
}

/// A `StreamKeyframesRequest` (keyframe, pose update or attach) as the stream reads it.
pub fn stream_message(data: &[u8]) {
    use loopd_proto::v1::stream_keyframes_request::Item;
    if let Ok(m) = loopd_proto::v1::StreamKeyframesRequest::decode(data) {
        match m.item {
            Some(Item::Keyframe(k)) => {
                if let Ok(kf) = crate::api::grpc::convert::keyframe(k) {
                    let _ = crate::validate::keyframe(&kf, &session());
                }
            }
            Some(Item::PoseUpdate(u)) => {
                if let Ok(u) = crate::api::grpc::convert::pose_update(u, "pose_update") {
                    let _ = crate::validate::pose_updates("pose_update", &[u]);
                }
            }
            Some(Item::PoseBatch(b)) => {
                if let Ok(poses) = crate::api::grpc::convert::pose_batch(b) {
                    let _ = crate::validate::pose_updates("pose_batch", &poses);
                }
            }
            Some(Item::Attach(_)) | None => {}
        }
    }
}

/// Image bytes of a keyframe (JPEG or PNG), against the session's size.
pub fn image(data: &[u8]) {
    let _ = crate::validate::image("image", data, 64, 48);
}

/// A depth image (16-bit PNG) of a keyframe whose colour image is valid.
pub fn depth_image(data: &[u8]) {
    use crate::domain::{Depth, KeyframeInput, Pose};
    static IMAGE: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    let png = IMAGE.get_or_init(|| {
        let mut out = Vec::new();
        image::DynamicImage::new_luma8(64, 48)
            .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .expect("a PNG encodes");
        out
    });
    let kf = KeyframeInput {
        session_id: "s".into(),
        keyframe_id: 0,
        timestamp: 0.0,
        image: png.clone(),
        world_from_camera: Pose::from_array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        depth: Depth::Image {
            png: data.to_vec(),
            scale: 5000.0,
        },
        applied_revision: 0,
    };
    let _ = crate::validate::keyframe(&kf, &session());
}

/// HTTP JSON bodies: every request type the API reads.
pub fn http_json(data: &[u8]) {
    use crate::api::http::types;
    let _ = serde_json::from_slice::<types::CreateSession>(data);
    let _ = serde_json::from_slice::<types::CreateToken>(data);
    if let Ok(b) = serde_json::from_slice::<types::AddKeyframe>(data) {
        use base64::Engine;
        let _ = base64::engine::general_purpose::STANDARD.decode(b.image_base64.as_bytes());
    }
    let _ = serde_json::from_slice::<types::QueryPlace>(data);
}

/// A configuration file.
pub fn config(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = crate::config::Config::from_toml(text, "fuzz input");
    }
}

/// An `authorization` value.
pub fn bearer(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = crate::auth::BearerToken::from_header(text);
    }
}

/// A fuzz target: untrusted bytes in, nothing out.
pub type Target = fn(&[u8]);

/// Every target by name, for the corpus replay and the fuzz binaries.
pub const TARGETS: &[(&str, Target)] = &[
    ("keyframe_message", keyframe_message),
    ("stream_message", stream_message),
    ("image", image),
    ("depth_image", depth_image),
    ("http_json", http_json),
    ("config", config),
    ("bearer", bearer),
];
