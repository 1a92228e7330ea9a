#!/usr/bin/env python3
"""Trajectory evaluation speed: `loopd eval` against evo on the same files, in one run.

Each case runs as a command line (process start, file parsing, association, alignment and
statistics included, as a user runs it) REPS times for each tool; the table shows the median wall
time and the ratio loopd / evo (below 1: loopd is faster). Both tools are also checked to agree
on the RMSE (relative difference printed; evo prints 6 decimals, so ~1e-6 is its rounding).
evo's time is mostly the Python interpreter and its imports (~0.7 s here).

Usage: tools/bench-eval.py [--evo-bin DIR] [--reps N]
  DIR holds evo_ape and evo_rpe (default: ~/.venvs/loopd-ref/bin, as README's reference venv).
  loopd comes from ${CARGO_TARGET_DIR:-target}/release/loopd; data from ${LOOPD_SHARED:-../shared}.
"""
import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("LOOPD_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data/traj_eval_vectors/evo_test_data"
BIN = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release/loopd"

# (name, evo subcommand + args, loopd eval args)
CASES = [
    ("KITTI 00 ORB, APE Sim(3), 4541 poses",
     ["evo_ape", "kitti", "KITTI_00_gt.txt", "KITTI_00_ORB.txt", "-as"],
     ["ate", "--format", "kitti", "--ref", "KITTI_00_gt.txt", "--est", "KITTI_00_ORB.txt", "--align", "sim3"]),
    ("KITTI 00 ORB, RPE 10 m",
     ["evo_rpe", "kitti", "KITTI_00_gt.txt", "KITTI_00_ORB.txt", "--delta", "10", "--delta_unit", "m"],
     ["rpe", "--format", "kitti", "--ref", "KITTI_00_gt.txt", "--est", "KITTI_00_ORB.txt", "--delta", "10", "--delta-unit", "m"]),
    ("fr2_desk ORB, APE SE(3), 2174 pairs",
     ["evo_ape", "tum", "fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt", "-a"],
     ["ate", "--format", "tum", "--ref", "fr2_desk_groundtruth.txt", "--est", "fr2_desk_ORB.txt", "--align", "se3"]),
    ("fr2_desk ORB, RPE rotation 1 frame",
     ["evo_rpe", "tum", "fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt", "--pose_relation", "angle_deg", "--delta", "1", "--delta_unit", "f"],
     ["rpe", "--format", "tum", "--ref", "fr2_desk_groundtruth.txt", "--est", "fr2_desk_ORB.txt", "--pose-relation", "angle_deg", "--delta", "1", "--delta-unit", "f"]),
]


def timed(cmd):
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=DATA, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if out.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{out.stderr}")
    return dt, out.stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--evo-bin", default=str(Path.home() / ".venvs/loopd-ref/bin"))
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args()
    evo_bin = Path(a.evo_bin)
    for tool in ("evo_ape", "evo_rpe"):
        if not (evo_bin / tool).exists():
            sys.exit(f"no {evo_bin / tool}: install evo (README, reference venv) or pass --evo-bin")
    if not BIN.exists():
        sys.exit(f"no {BIN}: run cargo build --release first")
    print(f"median of {a.reps} runs, wall time per command line (process start included)")
    print("| case | loopd (ms) | evo (ms) | loopd / evo | RMSE rel. diff |")
    print("|---|---|---|---|---|")
    for name, evo, loopd in CASES:
        evo_cmd = [str(evo_bin / evo[0])] + evo[1:]
        loopd_cmd = [str(BIN), "eval"] + loopd + ["--json"]
        t_l, t_e = [], []
        for _ in range(a.reps):
            dt, out_l = timed(loopd_cmd)
            t_l.append(dt)
            dt, out_e = timed(evo_cmd)
            t_e.append(dt)
        rmse_l = json.loads(out_l)["stats"]["rmse"]
        rmse_e = float(re.search(r"^\s*rmse\s+(\S+)", out_e, re.M).group(1))
        ml, me = statistics.median(t_l) * 1e3, statistics.median(t_e) * 1e3
        print(f"| {name} | {ml:.1f} | {me:.1f} | {ml / me:.3f} | {abs(rmse_l - rmse_e) / rmse_e:.1e} |")


if __name__ == "__main__":
    main()
