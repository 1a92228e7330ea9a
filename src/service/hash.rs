//! The content hash that tells an identical resend from a conflicting one.

use sha2::{Digest, Sha256};

use crate::domain::{Depth, KeyframeInput};

/// SHA-256 over the keyframe's timestamp, pose, image and depth (numbers as little-endian bits,
/// each part prefixed by a tag and its length so no two contents share an encoding).
pub fn content_hash(kf: &KeyframeInput) -> Vec<u8> {
    let mut h = Sha256::new();
    h.update(b"loopd-keyframe-v1");
    h.update(kf.timestamp.to_le_bytes());
    for v in kf.world_from_camera.to_array() {
        h.update(v.to_le_bytes());
    }
    h.update((kf.image.len() as u64).to_le_bytes());
    h.update(&kf.image);
    match &kf.depth {
        Depth::None => h.update(b"n"),
        Depth::Sparse(points) => {
            h.update(b"s");
            h.update((points.len() as u64).to_le_bytes());
            for p in points {
                for v in [p.u, p.v, p.inverse_depth] {
                    h.update(v.to_le_bytes());
                }
            }
        }
        Depth::Image { png, scale } => {
            h.update(b"i");
            h.update(scale.to_le_bytes());
            h.update((png.len() as u64).to_le_bytes());
            h.update(png);
        }
    }
    h.finalize().to_vec()
}
