#!/usr/bin/env python3
"""Measures an odometry's noise per keyframe step against ground truth, in the units of
`loopd-client run --odometry-noise` and `pipeline.optimisation.odometry_sigma`.

Model: the error of the relative pose between keyframes k and k+d is a random walk of d
independent steps, so its mean squared size grows linearly in d. Per step and axis:
  rotation    E[θ²(d)]     = 3·d·σ_r²   (θ: angle of the relative rotation error, rad)
  translation E[‖e_t(d)‖²] ≈ 3·d·σ_t²   (e_t: relative translation error after Sim(3) alignment)
σ² is the least-squares slope through the origin over d = 1..--max-delta; σ_t is printed in
median keyframe steps (the aligned odometry's median step length), as the server expects.
The log-scale σ is not observable this way when the steps are noise-dominated; it is not
printed.

Usage:
  tools/odometry-noise.py TRAJ.tum GROUNDTRUTH.txt [--max-delta 8]
TRAJ.tum: one keyframe pose per line, `t tx ty tz qx qy qz qw` (world_from_camera), e.g. the
`run/none/traj.tum` of tools/bench-e2e.sh. Needs numpy (the reference venv has it).
"""
import argparse

import numpy as np


def read_tum(path):
    rows = [
        [float(x) for x in line.split()[:8]]
        for line in open(path)
        if line.strip() and not line.startswith("#")
    ]
    return np.array(rows)


def quat_to_matrix(q):
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def umeyama_scale(x, y):
    """Scale of the Sim(3) that maps points x onto y (Umeyama 1991)."""
    xc, yc = x - x.mean(0), y - y.mean(0)
    u, d, vt = np.linalg.svd(yc.T @ xc / len(x))
    e = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        e[2, 2] = -1
    return np.trace(np.diag(d) @ e) / (xc**2).sum() * len(x)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("traj")
    ap.add_argument("groundtruth")
    ap.add_argument("--max-delta", type=int, default=8)
    ap.add_argument("--max-dt", type=float, default=0.02, help="timestamp association, s")
    a = ap.parse_args()
    est, gt = read_tum(a.traj), read_tum(a.groundtruth)
    idx = np.searchsorted(gt[:, 0], est[:, 0]).clip(1, len(gt) - 1)
    idx = np.where(abs(gt[idx - 1, 0] - est[:, 0]) < abs(gt[idx, 0] - est[:, 0]), idx - 1, idx)
    keep = abs(gt[idx, 0] - est[:, 0]) < a.max_dt
    est, gt = est[keep], gt[idx[keep]]
    s = umeyama_scale(est[:, 1:4], gt[:, 1:4])

    def pose(row, scale):
        t = np.eye(4)
        t[:3, :3] = quat_to_matrix(row[4:8])
        t[:3, 3] = row[1:4] * scale
        return t

    e_pose = [pose(r, s) for r in est]
    g_pose = [pose(r, 1.0) for r in gt]
    step = np.median([np.linalg.norm(e_pose[k][:3, 3] - e_pose[k - 1][:3, 3]) for k in range(1, len(e_pose))])
    gt_step = np.median([np.linalg.norm(g_pose[k][:3, 3] - g_pose[k - 1][:3, 3]) for k in range(1, len(g_pose))])
    ds, rot2, tr2 = [], [], []
    for d in range(1, a.max_delta + 1):
        r, t = [], []
        for k in range(len(est) - d):
            ge = np.linalg.inv(g_pose[k]) @ g_pose[k + d]
            ee = np.linalg.inv(e_pose[k]) @ e_pose[k + d]
            err = np.linalg.inv(ge) @ ee
            c = np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1)
            r.append(np.arccos(c) ** 2)
            t.append(np.sum(err[:3, 3] ** 2))
        ds.append(d)
        rot2.append(np.mean(r))
        tr2.append(np.mean(t))
    ds, rot2, tr2 = map(np.array, (ds, rot2, tr2))
    sig_r = np.sqrt((ds @ rot2) / (ds @ ds) / 3)
    sig_t = np.sqrt((ds @ tr2) / (ds @ ds) / 3)
    print(
        f"keyframes {len(est)}, alignment scale {s:.5f} m/unit, median step {step:.4f} m "
        f"(ground truth: {gt_step:.4f} m)"
    )
    print(" d  rms rot err (deg)  rms trans err (m)")
    for d, r, t in zip(ds, rot2, tr2):
        print(f"{d:2d}  {np.degrees(np.sqrt(r)):8.3f}  {np.sqrt(t):10.4f}")
    print(f"sigma per step: rotation {sig_r:.4f} rad, translation {sig_t:.4f} m = {sig_t / step:.2f} median steps")
    print(f"--odometry-noise {sig_t / step:.2f},{sig_r:.4f},<log-scale>")


if __name__ == "__main__":
    main()
