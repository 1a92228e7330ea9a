//! Random DINOv2 parameters (for timing and shape tests; not a trained model).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dinov2::config::{DinoV2Config, FfnKind};
use crate::dinov2::load::{HostBlock, HostDinoV2};
use crate::weights::HostTensor;

fn t(rng: &mut ChaCha8Rng, shape: &[usize], scale: f32, offset: f32) -> HostTensor {
    let n = shape.iter().product();
    let data = (0..n)
        .map(|_| offset + scale * (rng.random::<f32>() * 2.0 - 1.0))
        .collect();
    HostTensor {
        shape: shape.to_vec(),
        data,
    }
}

/// Uniformly random parameters of the given shape (linear weights `±1/√fan_in`, norms and
/// LayerScale around 1).
pub fn random_params(config: &DinoV2Config, seed: u64) -> HostDinoV2 {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let c = config.embed_dim;
    let h = config.ffn_hidden;
    let h_in = if config.ffn == FfnKind::SwiGlu {
        2 * h
    } else {
        h
    };
    let p = config.patch_size;
    let m2 = config.pos_grid * config.pos_grid;
    let s = |fan: usize| 1.0 / (fan as f32).sqrt();
    let blocks = (0..config.depth)
        .map(|_| HostBlock {
            norm1: (t(&mut r, &[c], 0.1, 1.0), t(&mut r, &[c], 0.1, 0.0)),
            qkv: (
                t(&mut r, &[c, 3 * c], s(c), 0.0),
                t(&mut r, &[3 * c], 0.1, 0.0),
            ),
            proj: (t(&mut r, &[c, c], s(c), 0.0), t(&mut r, &[c], 0.1, 0.0)),
            ls1: t(&mut r, &[c], 0.1, 1.0),
            norm2: (t(&mut r, &[c], 0.1, 1.0), t(&mut r, &[c], 0.1, 0.0)),
            ffn_in: (
                t(&mut r, &[c, h_in], s(c), 0.0),
                t(&mut r, &[h_in], 0.1, 0.0),
            ),
            ffn_out: (t(&mut r, &[h, c], s(h), 0.0), t(&mut r, &[c], 0.1, 0.0)),
            ls2: t(&mut r, &[c], 0.1, 1.0),
        })
        .collect();
    HostDinoV2 {
        config: config.clone(),
        patch_embed: (
            t(&mut r, &[c, 3, p, p], s(3 * p * p), 0.0),
            t(&mut r, &[c], 0.1, 0.0),
        ),
        cls_token: t(&mut r, &[c], 1.0, 0.0),
        register_tokens: t(&mut r, &[config.num_register_tokens, c], 1.0, 0.0),
        pos_embed: t(&mut r, &[1 + m2, c], 1.0, 0.0),
        blocks,
        norm: (t(&mut r, &[c], 0.1, 1.0), t(&mut r, &[c], 0.1, 0.0)),
    }
}
