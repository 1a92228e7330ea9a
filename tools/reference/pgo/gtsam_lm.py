#!/usr/bin/env python3
"""GTSAM's Levenberg–Marquardt on g2o pose graphs: the reference that `loopd-geometry`'s `g2o`
bench (and `tests/pgo_gtsam.rs` through the committed fixture) compares with.

For each FILE (EDGE_SE3:QUAT / VERTEX_SE3:QUAT) it reads the graph with `gtsam.readG2o(file,
is3D=True)` (which permutes g2o's [t, r] information into GTSAM's [r, t] order), fixes the first
pose with a tight prior (σ = 1e-6 on all six coordinates, as GTSAM's Pose3SLAMExample_g2o does
with its default prior), and runs `LevenbergMarquardtOptimizer` with default parameters. Prints
one JSON object per line: file, gtsam version, initial and final error (½ Σ rᵀΩr as
`graph.error` reports it, prior included), iterations, wall time of `optimize()` in seconds
(best of --repeat runs) and, with --poses DIR, writes the optimised poses as DIR/<name>.txt
(`id x y z qx qy qz qw`, one per line).

Usage: gtsam_lm.py [--repeat N] [--poses DIR] FILE...
Needs `gtsam` (PyPI, 4.3.0 here) in the reference venv (~/.venvs/loopd-ref).
"""
import argparse
import importlib.metadata
import json
import os
import time

import gtsam
import numpy as np


def solve(path, repeat):
    graph, initial = gtsam.readG2o(path, True)
    key0 = min(initial.keys())
    prior = gtsam.noiseModel.Diagonal.Variances(np.full(6, 1e-12))
    graph.add(gtsam.PriorFactorPose3(key0, initial.atPose3(key0), prior))
    params = gtsam.LevenbergMarquardtParams()
    best, result, iterations = None, None, 0
    for _ in range(repeat):
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
        t0 = time.perf_counter()
        result = opt.optimize()
        dt = time.perf_counter() - t0
        iterations = opt.iterations()
        best = dt if best is None else min(best, dt)
    return graph, initial, result, iterations, best


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--poses")
    a = ap.parse_args()
    for path in a.files:
        graph, initial, result, iterations, dt = solve(path, a.repeat)
        name = os.path.splitext(os.path.basename(path))[0]
        if a.poses:
            os.makedirs(a.poses, exist_ok=True)
            with open(os.path.join(a.poses, name + ".txt"), "w") as f:
                for k in sorted(result.keys()):
                    p = result.atPose3(k)
                    q = p.rotation().toQuaternion()
                    t = p.translation()
                    f.write(f"{k} {t[0]!r} {t[1]!r} {t[2]!r} {q.x()!r} {q.y()!r} {q.z()!r} {q.w()!r}\n")
        print(json.dumps({
            "file": name,
            "gtsam": importlib.metadata.version("gtsam"),
            "initial_error": graph.error(initial),
            "final_error": graph.error(result),
            "iterations": iterations,
            "time_s": dt,
        }), flush=True)


if __name__ == "__main__":
    main()
