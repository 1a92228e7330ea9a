#!/usr/bin/env python3
"""Re-solves the Sim(3) pose graph of tools/bench-e2e.sh `run` folders offline, with other σ,
to see what the loops the server verified would do under another weighting.

For each RUN folder (a `run` folder of tools/bench-e2e.sh: `none/traj.json` is the odometry
alone, `<backend>/loops.json` the verified loops) and each backend, the graph is the odometry
chain (edges from consecutive keyframe poses) plus every loop the server verified (status
accepted, downweighted or outlier; measured `match_from_query`), solved by plain least squares
on `r = [t_E / (σ_t·median step), rotvec(R_E) / σ_r, ln s_E / σ_s]` of `E = z⁻¹·T_i⁻¹·T_j`
(the server adds a Cauchy kernel, a χ² gate and the odometry innovation gate, so agreement is
approximate: ±0.0002 m on session 11's runs). Prints the change of the keyframe ATE (Sim(3)
alignment, as `loopd eval ate --align sim3`) against odometry alone.

Usage:
  tools/offline-pgo.py --runs RUN... --sigma ODO/LOOP [--sigma ODO/LOOP ...] [--leave-one-out]
                       [--oracle gt|place] [--oracle-gap N] [--oracle-per-query | --oracle-verified]
  ODO and LOOP are `t,r,s` (translation in median steps, rotation rad, log-scale), e.g.
  --sigma 1.3,0.025,0.01/5,0.02,0.3

`--oracle` replaces the verified loops by loops made from the ground truth, to bound what loop
closure can do with this odometry: every keyframe pair at least `--oracle-gap` keyframes apart
(default 15, the short exclusion) whose true relative pose is within 0.10 m and 10° (the false-loop
limits of `loopd eval loops`), or with `--oracle-per-query` only the nearest such earlier
keyframe of each query. `gt`: the true relative pose, its translation in odometry units (divided
by the odometry's Sim(3) alignment scale to the ground truth), scale 1. `place`: the true
relative rotation with zero translation and scale 1, i.e. a loop that says "same place", as
the verified loops on fr1_rpy mostly do. `--oracle-verified` keeps the pairs of the loops the
server verified (per backend) and replaces only their measurements, which separates how many
loops close from how well each is measured.
Needs numpy and scipy (the reference venv has them).
"""
import argparse
import json
import os

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

GT = os.path.join(os.environ.get("LOOPD_SHARED", "../shared"), "data/tum_fr1_rpy/groundtruth.txt")


def compose(a, b):
    return (a[0] * b[0], a[1] @ b[1], a[0] * a[1] @ b[2] + a[2])


def inverse(a):
    return (1 / a[0], a[1].T, -(1 / a[0]) * a[1].T @ a[2])


def sim3(p, s=1.0):
    return (s, Rotation.from_quat(p["rotation_xyzw"]).as_matrix(), np.array(p["translation"]))


def align(poses, gt):
    """Umeyama Sim(3) alignment of the positions of `poses` to `gt`: (s, R, mean_x, mean_y)."""
    x = np.array([p[2] for p in poses])
    y = np.array([g[2] for g in gt])
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    u, d, vt = np.linalg.svd(yc.T @ xc / len(x))
    e = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        e[2, 2] = -1
    return np.trace(np.diag(d) @ e) / (xc**2).sum() * len(x), u @ e @ vt, mx, my


def ate(poses, gt):
    s, r, mx, my = align(poses, gt)
    x = np.array([p[2] for p in poses])
    y = np.array([g[2] for g in gt])
    err = y - (s * (r @ x.T).T + (my - s * r @ mx))
    return np.sqrt((err**2).sum(1).mean())


def load(run, backend, gt):
    od = json.load(open(f"{run}/none/traj.json"))["poses"]
    ids = [p["keyframe_id"] for p in od]
    odo = [sim3(p["world_from_camera"]) for p in od]
    truth = []
    for p in od:
        g = gt[np.argmin(abs(gt[:, 0] - p["timestamp"]))]
        truth.append((1.0, Rotation.from_quat(g[4:8]).as_matrix(), g[1:4].copy()))
    loops = []
    for l in json.load(open(f"{run}/{backend}/loops.json"))["loops"]:
        m = l.get("match_from_query")
        if (
            l["status"] in ("accepted", "downweighted", "outlier")
            and m
            and l["match_keyframe_id"] in ids
            and l["query_keyframe_id"] in ids
        ):
            loops.append(
                (ids.index(l["match_keyframe_id"]), ids.index(l["query_keyframe_id"]), sim3(m["pose"], m["scale"]))
            )
    return odo, truth, loops


def oracle_measurement(truth, m, q, kind, scale):
    """`m_from_q` from the ground truth: the true relative pose with its translation in odometry
    units (`gt`) or zero (`place`), scale 1; and the true distance (m) and angle (degrees)."""
    rel = compose(inverse(truth[m]), truth[q])
    t = rel[2] / scale if kind == "gt" else np.zeros(3)
    return (1.0, rel[1], t), np.linalg.norm(rel[2]), np.degrees(Rotation.from_matrix(rel[1]).magnitude())


def oracle_measurements(odo, truth, kind, loops):
    """The verified loops' pairs with ground-truth measurements."""
    scale = align(odo, truth)[0]
    return [(m, q, oracle_measurement(truth, m, q, kind, scale)[0]) for m, q, _ in loops]


def oracle_loops(odo, truth, kind, gap, per_query):
    """Loops from the ground truth (see the module doc)."""
    scale = align(odo, truth)[0]
    loops = []
    for q in range(len(truth)):
        best = None
        for m in range(0, q - gap + 1):
            z, dist, angle = oracle_measurement(truth, m, q, kind, scale)
            if dist < 0.10 and angle < 10.0:
                if per_query:
                    if best is None or dist < best[0]:
                        best = (dist, (m, q, z))
                else:
                    loops.append((m, q, z))
        if best is not None:
            loops.append(best[1])
    return loops


def solve(odo, loops, so, sl):
    n = len(odo)
    step = np.median([np.linalg.norm(compose(inverse(odo[k - 1]), odo[k])[2]) for k in range(1, n)])
    edges = [(k - 1, k, compose(inverse(odo[k - 1]), odo[k]), (so[0] * step, so[1], so[2])) for k in range(1, n)]
    edges += [(m, q, z, (sl[0] * step, sl[1], sl[2])) for m, q, z in loops]
    x0 = np.zeros(7 * n)
    for k, c in enumerate(odo):
        x0[7 * k : 7 * k + 3] = c[2]
        x0[7 * k + 3 : 7 * k + 6] = Rotation.from_matrix(c[1]).as_rotvec()

    def unpack(x):
        return [
            (np.exp(x[7 * k + 6]), Rotation.from_rotvec(x[7 * k + 3 : 7 * k + 6]).as_matrix(), x[7 * k : 7 * k + 3])
            for k in range(n)
        ]

    def residuals(x):
        x = x.copy()
        x[:7] = x0[:7]  # gauge: the first keyframe stays
        p = unpack(x)
        r = []
        for i, j, z, s in edges:
            e = compose(inverse(z), compose(inverse(p[i]), p[j]))
            r += list(e[2] / s[0]) + list(Rotation.from_matrix(e[1]).as_rotvec() / s[1]) + [np.log(e[0]) / s[2]]
        return np.array(r)

    sparsity = lil_matrix((7 * len(edges), 7 * n), dtype=int)
    for e, (i, j, _, _) in enumerate(edges):
        sparsity[7 * e : 7 * e + 7, 7 * i : 7 * i + 7] = 1
        sparsity[7 * e : 7 * e + 7, 7 * j : 7 * j + 7] = 1
    sol = least_squares(residuals, x0, jac_sparsity=sparsity, method="trf", x_scale="jac", max_nfev=40)
    x = sol.x.copy()
    x[:7] = x0[:7]
    return unpack(x)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True)
    ap.add_argument("--backends", nargs="+", default=["bovw", "disk-vlad"])
    ap.add_argument("--sigma", action="append", required=True)
    ap.add_argument("--leave-one-out", action="store_true")
    ap.add_argument("--oracle", choices=["gt", "place"])
    ap.add_argument("--oracle-gap", type=int, default=15)
    ap.add_argument("--oracle-per-query", action="store_true")
    ap.add_argument("--oracle-verified", action="store_true")
    a = ap.parse_args()
    gt = np.loadtxt(GT)
    if a.oracle and not a.oracle_verified:
        a.backends = [a.backends[0]]
    data = {(r, b): load(r, b, gt) for r in a.runs for b in a.backends}
    if a.oracle and a.oracle_verified:
        data = {
            (r, f"{b} pairs, oracle-{a.oracle}"): (odo, truth, oracle_measurements(odo, truth, a.oracle, loops))
            for (r, b), (odo, truth, loops) in data.items()
        }
    elif a.oracle:
        data = {
            (r, f"oracle-{a.oracle}"): (odo, truth, oracle_loops(odo, truth, a.oracle, a.oracle_gap, a.oracle_per_query))
            for (r, _), (odo, truth, _) in data.items()
        }
    for spec in a.sigma:
        so, sl = (tuple(float(v) for v in part.split(",")) for part in spec.split("/"))
        deltas = []
        for (run, backend), (odo, truth, loops) in data.items():
            a0 = ate(odo, truth)
            a1 = ate(solve(odo, loops, so, sl), truth) if loops else a0
            deltas.append(a1 - a0)
            print(f"odometry {so} loop {sl} {run} {backend}: {len(loops)} loops, ATE {a0:.4f} -> {a1:.4f} ({a1 - a0:+.4f})")
            if a.leave_one_out and len(loops) > 1:
                for k, (m, q, _) in enumerate(loops):
                    only = ate(solve(odo, [loops[k]], so, sl), truth) - a0
                    without = ate(solve(odo, loops[:k] + loops[k + 1 :], so, sl), truth) - a0
                    print(f"    loop {m} <- {q} (keyframe positions): alone {only:+.4f}, all but it {without:+.4f}")
        print(f"odometry {so} loop {sl}: mean {np.mean(deltas):+.4f}, worst {max(deltas):+.4f}")


if __name__ == "__main__":
    main()
