#!/usr/bin/env python3
"""Which place-query candidates of a session were true revisits, per pipeline decision.

Reads a loopd database (the `place_queries` table: each query's best valid candidate, its score,
the threshold it was judged against and the decision) and a TUM ground truth, and calls a
candidate a true revisit when the ground-truth optical axes of the two keyframes are within
ANGLE degrees and their camera centres within DIST metres (defaults 20 degrees, 0.3 m: TUM fr1_rpy
rotates on the spot, so the viewing direction decides what is seen).

Usage: tools/threshold-audit.py DATA_DIR/loopd.sqlite3 GROUNDTRUTH.txt [--session ID]
       [--angle 20] [--dist 0.3]
Standard library only.
"""
import argparse
import bisect
import math
import sqlite3


def quat_axis(qx, qy, qz, qw):
    # Third column of R(q): the camera's z axis in the world (world_from_camera).
    return (2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx * qx + qy * qy))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("db")
    ap.add_argument("groundtruth")
    ap.add_argument("--session")
    ap.add_argument("--angle", type=float, default=20.0)
    ap.add_argument("--dist", type=float, default=0.3)
    a = ap.parse_args()
    gt = []
    for line in open(a.groundtruth):
        if line.startswith("#") or not line.strip():
            continue
        gt.append([float(x) for x in line.split()])
    gt.sort()
    stamps = [g[0] for g in gt]

    def nearest(t):
        i = bisect.bisect_left(stamps, t)
        c = [j for j in (i - 1, i) if 0 <= j < len(gt)]
        return gt[min(c, key=lambda j: abs(stamps[j] - t))]

    db = sqlite3.connect(a.db)
    sid = a.session or db.execute("SELECT id FROM sessions ORDER BY created_at LIMIT 1").fetchone()[0]
    ts = dict(db.execute("SELECT keyframe_id, timestamp FROM keyframes WHERE session_id = ?", (sid,)))
    rows = db.execute(
        "SELECT keyframe_id, match_session_id, match_keyframe_id, score, threshold, decision "
        "FROM place_queries WHERE session_id = ? AND score IS NOT NULL ORDER BY keyframe_id",
        (sid,),
    ).fetchall()
    stats = {}
    for q, ms, m, score, thr, decision in rows:
        if ms != sid:
            continue
        p, r = nearest(ts[q]), nearest(ts[m])
        u, v = quat_axis(*p[4:8]), quat_axis(*r[4:8])
        ang = math.degrees(math.acos(max(-1.0, min(1.0, sum(x * y for x, y in zip(u, v))))))
        dist = math.dist(p[1:4], r[1:4])
        true = ang < a.angle and dist < a.dist
        s = stats.setdefault(decision, [0, 0])
        s[0] += 1
        s[1] += true
        thr_s = f"{thr:.3f}" if thr is not None else "-"
        print(f"{q:>8} -> {m:<8} score {score:.3f} threshold {thr_s:>6} {decision:<16} "
              f"view {ang:5.1f} deg {dist:4.2f} m {'TRUE' if true else ''}")
    for d, (n, t) in sorted(stats.items()):
        print(f"{d}: {n} candidates, {t} true revisits")


if __name__ == "__main__":
    main()
