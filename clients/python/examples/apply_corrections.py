#!/usr/bin/env python3
"""How a Python odometry applies loopd's corrections.

The odometry keeps its own `world_from_camera` per keyframe and sends each one once. When a
`TrajectoryUpdate` arrives, keyframe k's correction is the Sim(3) that takes the pose the server
last had for it to its new one:

    C_k = new_k · old_k⁻¹              (old_k: what the server had; revision 0 = as sent)

The odometry applies C_k to its keyframe k and, for frames tracked since, the correction of the
nearest corrected keyframe; applying the correction to the server's *own* previous pose (not to
the odometry's current one) keeps a loop that both sides close from being corrected twice.
This file is the bookkeeping, with a toy odometry (ground-truth poses plus drift) so it runs:

    python examples/apply_corrections.py --server http://127.0.0.1:50051 \
        --dataset ../../shared/data/tum_fr1_rpy --poses ../../shared/data/tum_fr1_rpy/groundtruth.txt
"""

import argparse
import pathlib

import numpy as np

import loopd
from stream_tum import FR1, FR1_DISTORTION, read_rows


def sim3(pose: np.ndarray, scale: float) -> np.ndarray:
    """The 4×4 of x ↦ s·R·x + t from a rigid pose and a scale."""
    m = pose.copy()
    m[:3, :3] *= scale
    return m


class Corrections:
    """The server's last pose of every keyframe sent, and the odometry's poses."""

    def __init__(self):
        self.server = {}    # keyframe id -> Sim(3) 4×4 the server last had
        self.odometry = {}  # keyframe id -> the odometry's world_from_camera (4×4, Sim(3))

    def sent(self, kid: int, pose: np.ndarray):
        self.server[kid] = pose.copy()
        self.odometry[kid] = pose.copy()

    def apply(self, t: loopd.Trajectory) -> float:
        """Applies an update; returns the largest translation change (odometry units)."""
        largest = 0.0
        for p in t.poses:
            new = sim3(p.world_from_camera, p.scale)
            old = self.server.get(p.keyframe_id)
            if old is None:
                continue
            c = new @ np.linalg.inv(old)
            before = self.odometry[p.keyframe_id]
            self.odometry[p.keyframe_id] = c @ before
            largest = max(largest, float(np.linalg.norm(self.odometry[p.keyframe_id][:3, 3]
                                                       - before[:3, 3])))
            self.server[p.keyframe_id] = new
        return largest


def tum_to_matrix(v):
    return loopd.pose_from_wire(loopd.pose_to_wire(v))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--server", default="http://127.0.0.1:50051")
    ap.add_argument("--dataset", type=pathlib.Path, required=True)
    ap.add_argument("--poses", type=pathlib.Path, required=True)
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--drift", type=float, default=0.002, help="metres of drift per keyframe")
    a = ap.parse_args()
    gt = np.array([[float(v) for v in r] for r in read_rows(a.poses)])
    book = Corrections()

    def odometry():
        drift = np.eye(4)
        for i, (ts, rel) in enumerate(read_rows(a.dataset / "rgb.txt")[:: a.every]):
            t = float(ts)
            j = int(np.argmin(np.abs(gt[:, 0] - t)))
            drift[0, 3] += a.drift  # a toy odometry: the truth, drifting along x
            pose = drift @ tum_to_matrix(gt[j, 1:])
            book.sent(i, pose)
            yield loopd.Keyframe(i, t, (a.dataset / rel).read_bytes(), pose)

    with loopd.connect(a.server) as client:
        s = client.create_session(a.dataset.name + "-corrections",
                                  loopd.Intrinsics(*FR1, distortion=FR1_DISTORTION))
        for ev in client.stream(s.id, odometry(), follow_secs=30):
            if isinstance(ev, loopd.TrajectoryUpdate):
                moved = book.apply(ev.trajectory)
                print(f"revision {ev.trajectory.revision}: keyframes moved up to {moved:.3f}")


if __name__ == "__main__":
    main()
