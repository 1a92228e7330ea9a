#!/usr/bin/env python3
"""PyTorch side of `crates/loopd-place/examples/bench_dinov2.rs`.

Times transformers' Dinov2Model (random weights, default sdpa attention, full model) on one
3xSxS image for each S of --sizes (default 224, 322, 448) and prints the median milliseconds, space separated.
With --profile the same runs go through torch.profiler instead, which prints the self CPU time
per operator and image (linear layers `aten::addmm`, attention
`aten::_scaled_dot_product_flash_attention_for_cpu`, GELU, copies): the comparison for
loopd-place's DINOv2 host kernels.

    ~/.venvs/loopd-ref/bin/python tools/reference/dinov2/bench_torch.py --arch vits14 --sizes 448 --profile
"""
import argparse
import statistics
import time

import torch
from transformers import Dinov2Config, Dinov2Model

ARCH = {"vits14": (384, 12, 6), "vitb14": (768, 12, 12)}

ap = argparse.ArgumentParser()
ap.add_argument("--arch", required=True, choices=sorted(ARCH))
ap.add_argument("--threads", type=int, default=2)
ap.add_argument("--reps", type=int, default=3)
ap.add_argument("--sizes", default="224,322,448", help="comma-separated image sides")
ap.add_argument("--profile", action="store_true", help="per-operator times instead of the medians")
a = ap.parse_args()
torch.set_num_threads(a.threads)
dim, depth, heads = ARCH[a.arch]
cfg = Dinov2Config(hidden_size=dim, num_hidden_layers=depth, num_attention_heads=heads, image_size=518,
                   patch_size=14, layer_norm_eps=1e-6)
model = Dinov2Model(cfg).eval()
out = []
with torch.inference_mode():
    for s in (int(v) for v in a.sizes.split(",")):
        x = torch.ones(1, 3, s, s)
        model(pixel_values=x)
        if a.profile:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU]) as p:
                for _ in range(a.reps):
                    model(pixel_values=x)
            print(f"{a.arch} at {s}^2, {a.threads} threads, self CPU ms per image:")
            for e in sorted(p.key_averages(), key=lambda e: -e.self_cpu_time_total)[:10]:
                print(f"  {e.key:<52} {e.self_cpu_time_total / 1e3 / a.reps:8.1f}")
            continue
        ts = []
        for _ in range(a.reps):
            t0 = time.perf_counter()
            model(pixel_values=x)
            ts.append((time.perf_counter() - t0) * 1e3)
        out.append(statistics.median(ts))
if not a.profile:
    print(" ".join(f"{t:.3f}" for t in out))
