#!/usr/bin/env python3
"""Streams a TUM RGB-D sequence to loopd with poses from a trajectory file and prints the
corrections as they arrive.

    python examples/stream_tum.py --server http://127.0.0.1:50051 \
        --dataset ../../shared/data/tum_fr1_rpy --poses ../../shared/data/tum_fr1_rpy/groundtruth.txt

Poses are TUM lines `timestamp tx ty tz qx qy qz qw` (world_from_camera); each frame takes the
nearest within --max-dt seconds. Intrinsics are TUM fr1's unless --intrinsics "fx fy cx cy w h".
"""

import argparse
import pathlib

import numpy as np

import loopd

FR1 = (517.306408, 516.469215, 318.643040, 255.313989, 640, 480)
FR1_DISTORTION = (0.262383, -0.953104, -0.005358, 0.002628, 1.163314)


def read_rows(path):
    rows = []
    for line in pathlib.Path(path).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            rows.append(line.split())
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--server", default="http://127.0.0.1:50051")
    ap.add_argument("--token")
    ap.add_argument("--dataset", type=pathlib.Path, required=True)
    ap.add_argument("--poses", type=pathlib.Path, required=True)
    ap.add_argument("--every", type=int, default=3, help="send every N-th frame")
    ap.add_argument("--max-dt", type=float, default=0.02)
    ap.add_argument("--intrinsics", help='"fx fy cx cy width height" (default: TUM fr1)')
    ap.add_argument("--follow", type=float, default=30.0,
                    help="seconds to wait for loops after the last acknowledgement")
    a = ap.parse_args()

    poses = np.array([[float(v) for v in r] for r in read_rows(a.poses)])
    if a.intrinsics:
        fx, fy, cx, cy, w, h = (float(v) for v in a.intrinsics.split())
        intrinsics = loopd.Intrinsics(fx, fy, cx, cy, int(w), int(h))
    else:
        intrinsics = loopd.Intrinsics(*FR1, distortion=FR1_DISTORTION)

    def keyframes():
        for i, (ts, rel) in enumerate(read_rows(a.dataset / "rgb.txt")[:: a.every]):
            t = float(ts)
            j = int(np.argmin(np.abs(poses[:, 0] - t)))
            if abs(poses[j, 0] - t) > a.max_dt:
                continue
            yield loopd.Keyframe(i, t, (a.dataset / rel).read_bytes(), poses[j, 1:])

    with loopd.connect(a.server, token=a.token) as client:
        session = client.create_session(a.dataset.name, intrinsics)
        print(f"session {session.id} in map {session.map}")
        acked = 0
        for event in client.stream(session.id, keyframes(), follow_secs=a.follow):
            if isinstance(event, loopd.Ack):
                acked += 1
            elif isinstance(event, loopd.LoopClosed):
                print(f"loop: keyframe {event.query_keyframe_id} ↔ {event.match_keyframe_id} "
                      f"({event.inliers} inliers, similarity {event.similarity:.3f})")
            elif isinstance(event, loopd.TrajectoryUpdate):
                t = event.trajectory
                moved = max((np.linalg.norm(p.world_from_camera[:3, 3]) for p in t.poses), default=0)
                print(f"trajectory revision {t.revision}: {len(t.poses)} keyframes "
                      f"(farthest {moved:.2f} m from the origin)")
        print(f"{acked} keyframes acknowledged")


if __name__ == "__main__":
    main()
