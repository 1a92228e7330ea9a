#!/usr/bin/env python3
"""Parity fixtures for `crates/loopd-place` (DINOv2, AnyLoc preprocessing, VLAD, k-means).

Run once (from the repository root), with the reference venv and a checkout of the official
DINOv2 sources (github.com/facebookresearch/dinov2, only `dinov2/models` and `dinov2/layers`
are imported; xformers is not needed):

    XFORMERS_DISABLED=1 ~/.venvs/loopd-ref/bin/python tools/reference/dinov2/make_fixtures.py \
        --dinov2-src /tmp/dinov2src --out crates/loopd-place/tests/fixtures

What it writes (all small):

* `dinov2/<name>_official.pth`   state dict of the official `DinoVisionTransformer`
  (keys `blocks.{i}.attn.qkv`, `ls1.gamma`, `mlp.fc1` / `mlp.w12`, ..., fused qkv).
* `dinov2/<name>_hf.safetensors` the same weights in the Hugging Face hub layout
  (`embeddings.*`, `encoder.layer.{i}.attention.attention.{query,key,value}`, ...,
  `mlp.weights_in/weights_out` for SwiGLU), checked by loading it with transformers'
  own `from_pretrained` (no missing / unexpected keys).
* `dinov2/<name>_ref.safetensors` input pixels and reference outputs of the official model at
  an input size that forces positional-embedding interpolation: the raw (not normalised) query,
  key, value facets and the token facet of block `layer`, patches only (CLS and registers
  dropped), and the final normalised tokens `x_norm` (all tokens). For the plain model also
  `hf_value` / `hf_x_norm`: transformers' own forward, whose interpolation uses `size=`
  (no +0.1 offset), for loopd's `PosEmbedInterpolation::Size` mode.
* `anyloc_preprocess.safetensors` a random RGB u8 image and its AnyLoc demo preprocessing
  (ToTensor, ImageNet Normalize, long side resized with torchvision bicubic, antialias off,
  CenterCrop to multiples of 14).
* `vlad.safetensors`  random descriptors / centres and the VLAD of a NumPy transcription of
  AnyLoc's `VLAD.generate` (hard, cosine, intra-norm, one empty cluster).
* `c_centers_k8.pt` the VLAD centres saved as a bare tensor with `torch.save`, the format of
  AnyLoc's published `c_centers.pt`.
* `kmeans.safetensors` random data, the initial centres, and the centres and labels of
  `fast_pytorch_kmeans==0.1.6` `KMeans(mode="cosine", max_iter=100, tol=1e-4)`.
"""

import argparse
import json
import os
import sys
import tempfile

import numpy as np
import torch
from safetensors.numpy import save_file

# name, embed dim, depth, heads, registers, ffn, block whose facets are saved, input H x W
CONFIGS = [
    ("vit_tiny_gelu", 64, 3, 4, 0, "mlp", 1, (70, 98)),
    ("vit_tiny_reg4", 48, 2, 2, 4, "mlp", 1, (84, 70)),
    ("vit_tiny_swiglu", 64, 2, 2, 0, "swiglufused", 0, (70, 84)),
]
IMG_SIZE = 56  # 4 x 4 patch grid for the stored positional embedding
PATCH = 14


def randomise(model, gen):
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("gamma") or "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.3 * torch.randn(p.shape, generator=gen))
            elif name in ("cls_token", "pos_embed", "register_tokens", "mask_token"):
                p.copy_(torch.randn(p.shape, generator=gen))
            else:
                fan_in = p.shape[1] * (p[0].numel() // p.shape[1]) if p.dim() > 1 else p.shape[0]
                p.copy_(torch.randn(p.shape, generator=gen) / np.sqrt(fan_in))


def official_to_hf(sd, depth, swiglu):
    """Official DINOv2 key names -> Hugging Face hub layout (split q/k/v)."""
    out = {
        "embeddings.cls_token": sd["cls_token"],
        "embeddings.mask_token": sd["mask_token"],
        "embeddings.position_embeddings": sd["pos_embed"],
        "embeddings.patch_embeddings.projection.weight": sd["patch_embed.proj.weight"],
        "embeddings.patch_embeddings.projection.bias": sd["patch_embed.proj.bias"],
        "layernorm.weight": sd["norm.weight"],
        "layernorm.bias": sd["norm.bias"],
    }
    if "register_tokens" in sd:
        out["embeddings.register_tokens"] = sd["register_tokens"]
    for i in range(depth):
        b, h = f"blocks.{i}.", f"encoder.layer.{i}."
        qw, kw, vw = sd[b + "attn.qkv.weight"].chunk(3, dim=0)
        qb, kb, vb = sd[b + "attn.qkv.bias"].chunk(3, dim=0)
        for part, w, bias in (("query", qw, qb), ("key", kw, kb), ("value", vw, vb)):
            out[h + f"attention.attention.{part}.weight"] = w
            out[h + f"attention.attention.{part}.bias"] = bias
        out[h + "attention.output.dense.weight"] = sd[b + "attn.proj.weight"]
        out[h + "attention.output.dense.bias"] = sd[b + "attn.proj.bias"]
        out[h + "layer_scale1.lambda1"] = sd[b + "ls1.gamma"]
        out[h + "layer_scale2.lambda1"] = sd[b + "ls2.gamma"]
        for n in ("norm1", "norm2"):
            out[h + f"{n}.weight"] = sd[b + f"{n}.weight"]
            out[h + f"{n}.bias"] = sd[b + f"{n}.bias"]
        if swiglu:
            for s in ("weight", "bias"):
                out[h + f"mlp.weights_in.{s}"] = sd[b + f"mlp.w12.{s}"]
                out[h + f"mlp.weights_out.{s}"] = sd[b + f"mlp.w3.{s}"]
        else:
            for n in ("fc1", "fc2"):
                for s in ("weight", "bias"):
                    out[h + f"mlp.{n}.{s}"] = sd[b + f"mlp.{n}.{s}"]
    return {k: v.contiguous().clone() for k, v in out.items()}


def official_interpolation(emb_module):
    """Replace transformers' interpolation by a transcription of the official one."""
    import math

    def interp(embeddings, height, width):
        pos = emb_module.position_embeddings
        npatch = embeddings.shape[1] - 1
        n = pos.shape[1] - 1
        if npatch == n and height == width:
            return pos
        cls_pos, patch_pos = pos[:, :1], pos[:, 1:]
        dim = embeddings.shape[-1]
        h0, w0 = height // PATCH, width // PATCH
        m = int(math.sqrt(n))
        patch_pos = torch.nn.functional.interpolate(
            patch_pos.reshape(1, m, m, dim).permute(0, 3, 1, 2),
            scale_factor=((h0 + 0.1) / m, (w0 + 0.1) / m),
            mode="bicubic",
            antialias=False,
        )
        assert patch_pos.shape[-2:] == (h0, w0)
        return torch.cat((cls_pos, patch_pos.permute(0, 2, 3, 1).reshape(1, -1, dim)), dim=1)

    emb_module.interpolate_pos_encoding = interp


def facets_official(model, x, layer, n_skip):
    got = {}
    h1 = model.blocks[layer].attn.qkv.register_forward_hook(lambda m, i, o: got.__setitem__("qkv", o))
    h2 = model.blocks[layer].register_forward_hook(lambda m, i, o: got.__setitem__("token", o))
    with torch.no_grad():
        x_norm = model.norm(model.forward_features(x)["x_prenorm"])
    h1.remove()
    h2.remove()
    c = model.embed_dim
    qkv = got["qkv"][0, n_skip:]
    return {
        "query": qkv[:, :c],
        "key": qkv[:, c : 2 * c],
        "value": qkv[:, 2 * c :],
        "token": got["token"][0, n_skip:],
        "x_norm": x_norm[0],
    }


def facets_hf(model, x, layer, n_skip):
    got = {}
    lay = model.encoder.layer[layer]
    hooks = [
        lay.attention.q_proj.register_forward_hook(lambda m, i, o: got.__setitem__("query", o)),
        lay.attention.k_proj.register_forward_hook(lambda m, i, o: got.__setitem__("key", o)),
        lay.attention.v_proj.register_forward_hook(lambda m, i, o: got.__setitem__("value", o)),
        lay.register_forward_hook(lambda m, i, o: got.__setitem__("token", o)),
    ]
    with torch.no_grad():
        out = model(pixel_values=x).last_hidden_state
    for h in hooks:
        h.remove()
    res = {k: got[k][0, n_skip:] for k in ("query", "key", "value", "token")}
    res["x_norm"] = out[0]
    return res


def make_dinov2(args, gen):
    sys.path.insert(0, args.dinov2_src)
    from dinov2.models.vision_transformer import DinoVisionTransformer
    from transformers import Dinov2Config, Dinov2Model, Dinov2WithRegistersConfig, Dinov2WithRegistersModel

    out_dir = os.path.join(args.out, "dinov2")
    os.makedirs(out_dir, exist_ok=True)
    summary = {}
    for name, dim, depth, heads, regs, ffn, layer, (h, w) in CONFIGS:
        model = DinoVisionTransformer(
            img_size=IMG_SIZE, patch_size=PATCH, embed_dim=dim, depth=depth, num_heads=heads,
            mlp_ratio=4, init_values=1.0, ffn_layer=ffn, block_chunks=0, num_register_tokens=regs,
            interpolate_antialias=False, interpolate_offset=0.1,
        ).eval()
        randomise(model, gen)
        sd = {k: v.detach().clone() for k, v in model.state_dict().items()}
        torch.save(sd, os.path.join(out_dir, f"{name}_official.pth"))

        hf_sd = official_to_hf(sd, depth, ffn != "mlp")
        hf_path = os.path.join(out_dir, f"{name}_hf.safetensors")
        save_file({k: v.numpy() for k, v in hf_sd.items()}, hf_path)

        common = dict(
            hidden_size=dim, num_hidden_layers=depth, num_attention_heads=heads, mlp_ratio=4,
            image_size=IMG_SIZE, patch_size=PATCH, layer_norm_eps=1e-6, layerscale_value=1.0,
            use_swiglu_ffn=ffn != "mlp", hidden_act="gelu", qkv_bias=True,
        )
        if regs:
            cfg, cls = Dinov2WithRegistersConfig(num_register_tokens=regs, **common), Dinov2WithRegistersModel
        else:
            cfg, cls = Dinov2Config(**common), Dinov2Model
        with tempfile.TemporaryDirectory() as tmp:
            cfg.save_pretrained(tmp)
            save_file({k: v.numpy() for k, v in hf_sd.items()}, os.path.join(tmp, "model.safetensors"),
                      metadata={"format": "pt"})
            hf, info = cls.from_pretrained(tmp, output_loading_info=True, attn_implementation="eager")
        assert not any(info[k] for k in ("missing_keys", "unexpected_keys", "mismatched_keys")), info
        hf = hf.eval()

        x = torch.randn(1, 3, h, w, generator=gen)
        n_skip = 1 + regs
        ref = facets_official(model, x, layer, n_skip)
        hf_native = facets_hf(hf, x, layer, n_skip)
        official_interpolation(hf.embeddings)
        hf_off = facets_hf(hf, x, layer, n_skip)
        for k in ref:
            err = (hf_off[k] - ref[k]).abs().max().item() / ref[k].abs().max().item()
            assert err < 1e-5, (name, k, err)
        tensors = {"pixels": x[0].numpy()}
        tensors.update({k: v.numpy() for k, v in ref.items()})
        if not regs:
            tensors["hf_value"] = hf_native["value"].numpy()
            tensors["hf_x_norm"] = hf_native["x_norm"].numpy()
        meta = {"layer": str(layer), "registers": str(regs), "heads": str(heads), "ffn": ffn}
        save_file({k: np.ascontiguousarray(v, dtype=np.float32) for k, v in tensors.items()},
                  os.path.join(out_dir, f"{name}_ref.safetensors"), metadata=meta)
        summary[name] = {"hf_native_vs_official_value_max_abs": float(
            (hf_native["value"] - ref["value"]).abs().max())}
    print(json.dumps(summary, indent=1))


def make_preprocess(args, gen):
    import torchvision.transforms as T
    import torchvision.transforms.functional as TF

    rng = np.random.default_rng(7)
    img = rng.integers(0, 256, size=(45, 61, 3), dtype=np.uint8)
    max_size = 40
    t = T.Compose([T.ToTensor(), T.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225])])
    from PIL import Image

    x = t(Image.fromarray(img))
    c, h, w = x.shape
    if max(h, w) > max_size:  # anyloc_vlad_generate.py resize rule
        if h == max(h, w):
            w, h = int(w * max_size / h), max_size
        else:
            h, w = int(h * max_size / w), max_size
        x = TF.resize(x, (h, w), interpolation=T.InterpolationMode.BICUBIC, antialias=False)
    x = T.CenterCrop(((h // 14) * 14, (w // 14) * 14))(x)
    save_file({"image_u8": img, "pixels": x.numpy().astype(np.float32)},
              os.path.join(args.out, "anyloc_preprocess.safetensors"),
              metadata={"max_size": str(max_size)})


def normalize(v, axis=-1):
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, 1e-12)


def vlad_numpy(descs, centres):
    """AnyLoc demo/utilities.py VLAD.generate, hard mode, cosine, intra_norm, norm_descs."""
    d = normalize(descs)
    sim = (d / (np.linalg.norm(d, axis=1, keepdims=True) + 1e-8)) @ (
        centres / (np.linalg.norm(centres, axis=1, keepdims=True) + 1e-8)).T
    labels = sim.argmax(axis=1)
    un = np.zeros_like(centres)
    for k in sorted(set(labels.tolist())):
        un[k] = normalize((d[labels == k] - centres[k]).sum(axis=0))
    return normalize(un.reshape(-1)), labels


def make_vlad_kmeans(args, gen):
    rng = np.random.default_rng(11)
    n, dim, k = 300, 16, 8
    descs = (rng.standard_normal((n, dim)) + 1.0).astype(np.float64)
    centres = normalize(rng.standard_normal((k, dim)) + 1.0) * 0.8
    centres[k - 1] = -np.ones(dim) * 0.5  # never the most similar: an empty cluster
    vlad, labels = vlad_numpy(descs, centres)
    assert (labels != k - 1).all()
    save_file({"descs": descs.astype(np.float32), "centres": centres.astype(np.float32),
               "vlad": vlad.astype(np.float32), "labels": labels.astype(np.int64)},
              os.path.join(args.out, "vlad.safetensors"))
    # A bare torch.save(tensor) file, as AnyLoc's published c_centers.pt.
    torch.save(torch.from_numpy(centres.astype(np.float32)), os.path.join(args.out, "c_centers_k8.pt"))

    from fast_pytorch_kmeans import KMeans

    x = normalize(rng.standard_normal((400, 8)) + 0.3 * rng.standard_normal((1, 8))).astype(np.float32)
    init_idx = rng.choice(400, size=6, replace=False)
    km = KMeans(n_clusters=6, mode="cosine", max_iter=100, tol=1e-4, verbose=0)
    xt = torch.from_numpy(x)
    labels = km.fit_predict(xt, centroids=xt[torch.from_numpy(init_idx)].clone())
    save_file({"x": x, "init_idx": init_idx.astype(np.int64),
               "centres": km.centroids.numpy().astype(np.float32), "labels": labels.numpy().astype(np.int64)},
              os.path.join(args.out, "kmeans.safetensors"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dinov2-src", required=True, help="folder holding the official `dinov2` package")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.set_grad_enabled(False)
    gen = torch.Generator().manual_seed(1234)
    make_dinov2(args, gen)
    # burn 0.22.1's PyTorch reader (zip 9.9.0) rejects torch 2.15 archives whose record name
    # (the file stem) is exactly 21 characters long ("Invalid Central Directory header");
    # torch.load and Python's zipfile read them. Kept as a regression fixture (ignored test).
    torch.save({"cls_token": torch.zeros(1, 1, 4)}, os.path.join(args.out, "torch_zip_name_len_21.pth"))
    make_preprocess(args, gen)
    make_vlad_kmeans(args, gen)


if __name__ == "__main__":
    main()
