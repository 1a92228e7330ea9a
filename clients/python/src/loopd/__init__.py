"""Python client of loopd, the loop-closure server for monocular visual SLAM.

    import loopd
    with loopd.connect("http://127.0.0.1:50051") as client:
        s = client.create_session("run-1", loopd.Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480))
        for event in client.stream(s.id, keyframes, follow_secs=5):
            ...
"""

from .client import (Ack, Client, Event, Intrinsics, Keyframe, KeyframePose, LoopClosed, Session,
                     Trajectory, TrajectoryUpdate, connect, pose_from_wire, pose_to_wire)
from .errors import KeyframeRejected, LoopdError

__all__ = ["Ack", "Client", "Event", "Intrinsics", "Keyframe", "KeyframePose", "KeyframeRejected",
           "LoopClosed", "LoopdError", "Session", "Trajectory", "TrajectoryUpdate", "connect",
           "pose_from_wire", "pose_to_wire"]
