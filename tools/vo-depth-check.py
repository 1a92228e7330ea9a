#!/usr/bin/env python3
"""How good are the sparse depths a client sent? Per keyframe, against TUM's depth images.

Reads a loopd database (keyframes with `depth_kind = 'sparse'`: f32 triples u, v, inverse depth,
as `loopd-client run` sends its patch depths) and the dataset's depth images (`depth.txt`,
16-bit PNG, 5000 units per metre; matched to keyframes within 20 ms). For every keyframe with a
depth image it prints the scale (median of z_sent / z_sensor: monocular depths have an arbitrary
scale) and, after that scale, the median and 80th percentile of |z_sent / (scale·z_sensor) − 1|.

Usage: tools/vo-depth-check.py DATA_DIR/loopd.sqlite3 [DATASET_DIR]
  (a data directory kept by `tools/bench-e2e.sh --modes run --keep-data`; DATASET_DIR defaults to
  ../shared/data/tum_fr1_rpy). Needs numpy and Pillow (the reference venv has both).
"""
import sqlite3
import sys
from pathlib import Path

import numpy as np
from PIL import Image


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    db = sys.argv[1]
    ds = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parent.parent.parent / "shared/data/tum_fr1_rpy"
    rows = [l.split() for l in open(ds / "depth.txt") if not l.startswith("#")]
    stamps = np.array([float(r[0]) for r in rows])
    files = [r[1] for r in rows]
    con = sqlite3.connect(db)
    query = "select keyframe_id, timestamp, depth from keyframes where depth_kind = 'sparse' order by keyframe_id"
    for kf, ts, blob in con.execute(query):
        i = int(np.argmin(abs(stamps - ts)))
        if abs(stamps[i] - ts) > 0.02 or blob is None:
            continue
        pts = np.frombuffer(blob, dtype="<f4").reshape(-1, 3)
        depth = np.asarray(Image.open(ds / files[i]), dtype=np.float64) / 5000.0
        h, w = depth.shape
        pairs = []
        for u, v, inv in pts:
            ui, vi = int(round(u)), int(round(v))
            if inv > 0 and 0 <= ui < w and 0 <= vi < h and depth[vi, ui] > 0:
                pairs.append((1.0 / inv, depth[vi, ui]))
        if len(pairs) < 5:
            continue
        z = np.array(pairs)
        ratio = z[:, 0] / z[:, 1]
        scale = np.median(ratio)
        rel = np.abs(ratio / scale - 1)
        print(f"keyframe {kf}: {len(pts)} points, {len(z)} with sensor depth, scale {scale:.3f}, "
              f"median rel. error {np.median(rel):.3f}, 80th percentile {np.percentile(rel, 80):.3f}")


if __name__ == "__main__":
    main()
