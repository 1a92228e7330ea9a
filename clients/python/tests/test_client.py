"""The Python client against a real loopd server: sessions, streaming with acknowledgements, a
trajectory update after a loop, refused keyframes as exceptions naming the gRPC code and the
server's message, and streaming through a server restart."""

import threading
import time

import grpc
import numpy as np
import pytest

import loopd
from conftest import INTRINSICS


def there_and_back(tum, n=20, step=3):
    """n frames out and the same frames back (new ids and later stamps): every frame of the way
    back revisits one of the way out."""
    out = tum[: n * step : step]
    seq = out + out[::-1]
    return [loopd.Keyframe(keyframe_id=i, timestamp=1000.0 + 0.1 * i, image=p.read_bytes(),
                           world_from_camera=tuple(g)) for i, (_, p, g) in enumerate(seq)]


def test_sessions_are_created_and_read_back(server):
    with loopd.connect(server.url) as c:
        s = c.create_session("py-1", loopd.Intrinsics(**INTRINSICS))
        assert s.name == "py-1" and s.id and s.map
        assert c.get_session(s.id).id == s.id
        with pytest.raises(loopd.LoopdError) as e:
            c.get_session("no-such-session")
        assert e.value.code == grpc.StatusCode.NOT_FOUND
        assert "NOT_FOUND" in str(e.value)


def test_a_stream_is_acknowledged_and_closes_a_loop_with_a_trajectory_update(server, tum):
    kfs = there_and_back(tum)
    with loopd.connect(server.url) as c:
        s = c.create_session("py-loop", loopd.Intrinsics(**INTRINSICS))
        acks, loops, updates = [], [], []
        deadline = time.monotonic() + 600
        for ev in c.stream(s.id, kfs, follow_secs=60):
            if isinstance(ev, loopd.Ack):
                acks.append(ev.keyframe_id)
            elif isinstance(ev, loopd.LoopClosed):
                loops.append(ev)
            elif isinstance(ev, loopd.TrajectoryUpdate):
                updates.append(ev.trajectory)
                if len(acks) == len(kfs):
                    break
            assert time.monotonic() < deadline
        assert sorted(acks) == list(range(len(kfs)))
        assert loops, "no loop closed on the way back"
        assert all(l.match_keyframe_id < l.query_keyframe_id for l in loops)
        assert updates and updates[-1].revision >= 1
        # The update is the server's trajectory: the same revision reads back.
        t = c.trajectory(s.id)
        assert t.revision >= updates[-1].revision and len(t.poses) == len(kfs)
        # Poses round-trip: keyframe 0 as sent (revision 0 anchors the first keyframe).
        sent = loopd.pose_to_wire(kfs[0].world_from_camera)
        assert np.allclose(loopd.pose_from_wire(sent)[:3, 3], kfs[0].world_from_camera[:3])
        statuses = {l.status for l in c.loops(s.id)}
        assert "accepted" in statuses
        # A place query with a frame between keyframes 5 and 6 (fr1_rpy frame 16; keyframes are
        # every third frame, sent on the way out and again on the way back) finds one of them,
        # confirmed by the server's verification as the same place.
        near = {5, 6, len(kfs) - 1 - 5, len(kfs) - 1 - 6}
        hits = c.query_place(s.map, tum[16][1].read_bytes(), loopd.Intrinsics(**INTRINSICS),
                             top_k=3)
        assert hits and hits[0].keyframe_id in near, hits[0]
        assert hits[0].same_place and hits[0].inliers > 0, hits[0]


def test_an_invalid_keyframe_raises_with_the_servers_message(server, tum):
    with loopd.connect(server.url) as c:
        s = c.create_session("py-bad", loopd.Intrinsics(**INTRINSICS))
        bad = loopd.Keyframe(0, 1.0, b"not an image", (0, 0, 0, 0, 0, 0, 1))
        with pytest.raises(loopd.LoopdError) as e:
            c.add_keyframe(s.id, bad)
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
        assert "image" in e.value.message
        with pytest.raises(loopd.KeyframeRejected) as e:
            list(c.stream(s.id, [bad]))
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT and e.value.keyframe_id == 0
        # A numpy frame of the wrong size is refused too, naming the size.
        small = loopd.Keyframe(1, 2.0, np.zeros((10, 10), np.uint8), (0, 0, 0, 0, 0, 0, 1))
        with pytest.raises(loopd.LoopdError) as e:
            c.add_keyframe(s.id, small)
        assert "10" in e.value.message


def test_streaming_resumes_after_the_server_restarts(server, tum):
    kfs = [loopd.Keyframe(i, 1.0 + i, p.read_bytes(), tuple(g))
           for i, (_, p, g) in enumerate(tum[:12])]
    with loopd.connect(server.url) as c:
        s = c.create_session("py-restart", loopd.Intrinsics(**INTRINSICS))

        def slow():
            for i, k in enumerate(kfs):
                if i == 6:
                    server.kill()
                    threading.Timer(2.0, server.start).start()
                yield k
                time.sleep(0.05)

        acks = {ev.keyframe_id for ev in c.stream(s.id, slow(), reconnect_secs=60)
                if isinstance(ev, loopd.Ack)}
        assert acks == set(range(len(kfs)))
        assert c.get_session(s.id).keyframe_count == len(kfs)
