"""The loopd client: sessions, a keyframe stream that yields acknowledgements, loops and
trajectory updates, and the read calls. Poses are ``world_from_camera`` 4×4 numpy arrays
(rotation and translation; loopd's Sim(3) scale comes separately where it applies)."""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Optional, Sequence, Union

import grpc
import numpy as np

from ._png import encode_png
from .errors import KeyframeRejected, LoopdError, from_rpc_error, status_code
from .v1 import common_pb2, keyframes_pb2, loop_closure_pb2_grpc, pipeline_pb2, sessions_pb2

PoseLike = Union[np.ndarray, Sequence[float], tuple]


# ---------------------------------------------------------------------------------------------
# Poses


def _quat_to_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    q = np.array([qw, qx, qy, qz], float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"quaternion ({qx}, {qy}, {qz}, {qw}) has no direction")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _matrix_to_quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """(qx, qy, qz, qw) of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s
    return float(x), float(y), float(z), float(w)


def pose_to_wire(pose: PoseLike) -> common_pb2.Pose:
    """A 4×4 ``world_from_camera`` matrix, or ``(t, q)`` with t = (x, y, z) metres and
    q = (qx, qy, qz, qw), or a TUM row ``(tx, ty, tz, qx, qy, qz, qw)``, as a wire pose."""
    if isinstance(pose, tuple) and len(pose) == 2:
        t, q = np.asarray(pose[0], float), np.asarray(pose[1], float)
    else:
        a = np.asarray(pose, float)
        if a.shape == (4, 4):
            t, q = a[:3, 3], np.array(_matrix_to_quat(a[:3, :3]))
        elif a.shape == (7,):
            t, q = a[:3], a[3:]
        else:
            raise ValueError(f"pose of shape {a.shape}: expected 4×4, (t, q) or 7 values")
    if t.shape != (3,) or q.shape != (4,) or not (np.isfinite(t).all() and np.isfinite(q).all()):
        raise ValueError("pose: t must be 3 finite values and q 4 (qx, qy, qz, qw)")
    return common_pb2.Pose(tx=t[0], ty=t[1], tz=t[2], qx=q[0], qy=q[1], qz=q[2], qw=q[3])


def pose_from_wire(p: common_pb2.Pose) -> np.ndarray:
    """The 4×4 matrix of a wire pose."""
    m = np.eye(4)
    m[:3, :3] = _quat_to_matrix(p.qx, p.qy, p.qz, p.qw)
    m[:3, 3] = (p.tx, p.ty, p.tz)
    return m


# ---------------------------------------------------------------------------------------------
# Values


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels) with OpenCV distortion ``k1 k2 p1 p2 [k3]`` of the images."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: Sequence[float] = ()

    def to_wire(self) -> common_pb2.CameraIntrinsics:
        return common_pb2.CameraIntrinsics(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy,
                                           width=self.width, height=self.height,
                                           distortion=list(self.distortion))


@dataclass(frozen=True)
class Session:
    id: str
    name: str
    map: str
    keyframe_count: int
    trajectory_revision: int


@dataclass
class Keyframe:
    """One keyframe to send.

    ``image`` is encoded JPEG/PNG bytes or a numpy array (H×W grey or H×W×3 RGB uint8, sent as
    PNG); ``world_from_camera`` any :func:`pose_to_wire` form; ``depth`` an optional H×W uint16
    array with ``depth_scale`` units per metre.
    """

    keyframe_id: int
    timestamp: float
    image: Union[bytes, np.ndarray]
    world_from_camera: PoseLike
    depth: Optional[np.ndarray] = None
    depth_scale: float = 1000.0
    applied_revision: int = 0

    def to_wire(self, session_id: str) -> keyframes_pb2.Keyframe:
        image = self.image if isinstance(self.image, (bytes, bytearray)) else encode_png(self.image)
        kf = keyframes_pb2.Keyframe(session_id=session_id, keyframe_id=self.keyframe_id,
                                    timestamp=self.timestamp, image=bytes(image),
                                    world_from_camera=pose_to_wire(self.world_from_camera),
                                    applied_revision=self.applied_revision)
        if self.depth is not None:
            kf.depth_image.CopyFrom(keyframes_pb2.DepthImage(
                png=encode_png(np.asarray(self.depth, np.uint16)), scale=self.depth_scale))
        return kf


@dataclass(frozen=True)
class Ack:
    """The keyframe is durable on the server (``duplicate``: an identical resend)."""

    keyframe_id: int
    duplicate: bool


@dataclass(frozen=True)
class LoopClosed:
    """An accepted loop: ``match_from_query`` (4×4) and its ``scale`` (Sim(3))."""

    query_keyframe_id: int
    match_session_id: str
    match_keyframe_id: int
    inliers: int
    similarity: float
    match_from_query: np.ndarray
    scale: float


@dataclass(frozen=True)
class KeyframePose:
    keyframe_id: int
    timestamp: float
    world_from_camera: np.ndarray
    #: Sim(3) scale of the keyframe after optimisation (1 = as sent).
    scale: float


@dataclass(frozen=True)
class Trajectory:
    """Revision 0 = the poses as sent, n = after the n-th optimisation."""

    session_id: str
    revision: int
    poses: list = field(default_factory=list)

    @staticmethod
    def from_wire(t: keyframes_pb2.Trajectory) -> "Trajectory":
        return Trajectory(t.session_id, t.revision, [
            KeyframePose(p.keyframe_id, p.timestamp, pose_from_wire(p.world_from_camera), p.scale)
            for p in t.poses])


@dataclass(frozen=True)
class TrajectoryUpdate:
    trajectory: Trajectory


Event = Union[Ack, LoopClosed, TrajectoryUpdate, KeyframeRejected]


def _sim3(s) -> tuple[np.ndarray, float]:
    """A wire Sim(3) (p_a = s·R·p_b + t) as its rigid part (4×4) and its scale."""
    return pose_from_wire(s.pose), s.scale


# ---------------------------------------------------------------------------------------------
# The client

_RETRYABLE = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.CANCELLED)


class Client:
    """A connection to one loopd server (see :func:`connect`)."""

    def __init__(self, channel: grpc.Channel, token: Optional[str] = None):
        self._channel = channel
        self._stub = loop_closure_pb2_grpc.LoopClosureStub(channel)
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, name: str, request, timeout: float = 30.0):
        try:
            return getattr(self._stub, name)(request, metadata=self._metadata, timeout=timeout)
        except grpc.RpcError as e:
            raise from_rpc_error(e, name) from None

    def create_session(self, name: str, intrinsics: Intrinsics, map: Optional[str] = None) -> Session:
        """A new session for images of ``intrinsics``, in map ``map`` (a new map when None)."""
        s = self._call("CreateSession", sessions_pb2.CreateSessionRequest(
            name=name, intrinsics=intrinsics.to_wire(), map=map or ""))
        return Session(s.id, s.name, s.map, s.keyframe_count, s.trajectory_revision)

    def get_session(self, session_id: str) -> Session:
        s = self._call("GetSession", sessions_pb2.GetSessionRequest(session_id=session_id))
        return Session(s.id, s.name, s.map, s.keyframe_count, s.trajectory_revision)

    def add_keyframe(self, session_id: str, keyframe: Keyframe) -> Ack:
        """Sends one keyframe in a unary call; raises :class:`LoopdError` when it is refused."""
        a = self._call("AddKeyframe", keyframe.to_wire(session_id))
        return Ack(a.keyframe_id, a.duplicate)

    def trajectory(self, session_id: str) -> Trajectory:
        return Trajectory.from_wire(self._call(
            "GetTrajectory", keyframes_pb2.GetTrajectoryRequest(session_id=session_id)))

    def loops(self, session_id: str) -> list:
        """Every loop tried for the session (``status``: accepted, rejected, ...; ``reason``)."""
        return list(self._call("ListLoops", keyframes_pb2.ListLoopsRequest(
            session_id=session_id)).loops)

    def pipeline_status(self, session_id: str):
        return self._call("GetPipelineStatus",
                          pipeline_pb2.GetPipelineStatusRequest(session_id=session_id))

    def query_place(self, map: str, image: Union[bytes, np.ndarray], intrinsics: Intrinsics,
                    top_k: int = 5, verify: bool = True) -> list:
        """The map's keyframes most like ``image`` (``PlaceHit`` messages, best first)."""
        data = image if isinstance(image, (bytes, bytearray)) else encode_png(image)
        return list(self._call("QueryPlace", pipeline_pb2.QueryPlaceRequest(
            map=map, image=bytes(data), intrinsics=intrinsics.to_wire(), top_k=top_k,
            verify=verify), timeout=120.0).hits)

    def stream(self, session_id: str, keyframes: Iterable[Keyframe], *, follow_secs: float = 0.0,
               raise_on_reject: bool = True, reconnect_secs: float = 60.0) -> Iterator[Event]:
        """Streams ``keyframes`` and yields what the server sends back, in order.

        Yields :class:`Ack` per durable keyframe, :class:`LoopClosed` and
        :class:`TrajectoryUpdate` as the server closes loops. A refused keyframe raises
        :class:`KeyframeRejected` (or is yielded with ``raise_on_reject=False``). After the last
        keyframe is acknowledged the stream stays open for ``follow_secs`` more seconds of
        silence, for loops and updates that follow. When the server is unreachable the stream
        is reopened for up to ``reconnect_secs`` and unacknowledged keyframes are sent again (the
        server acknowledges an identical resend again, so nothing is stored twice).
        """
        source = iter(keyframes)
        source_lock = threading.Lock()
        # Sent and not yet acknowledged (or refused), in the order sent: resent after a reconnect.
        pending: dict[int, keyframes_pb2.Keyframe] = {}
        state = {"exhausted": False}
        lost_since: Optional[float] = None
        while True:
            done = threading.Event()

            def requests(done=done):
                # Each attempt sends what is pending, then pulls new keyframes; a keyframe pulled
                # by an earlier attempt's thread after it ended is pending too, so it goes out here.
                sent: set[int] = set()
                yield keyframes_pb2.StreamKeyframesRequest(
                    attach=keyframes_pb2.Attach(session_id=session_id))
                while not done.is_set():
                    for kid, wire in list(pending.items()):
                        if kid not in sent:
                            sent.add(kid)
                            yield keyframes_pb2.StreamKeyframesRequest(keyframe=wire)
                    if state["exhausted"]:
                        done.wait(0.2)
                        continue
                    with source_lock:
                        try:
                            k = next(source)
                        except StopIteration:
                            state["exhausted"] = True
                            continue
                    wire = k.to_wire(session_id)
                    pending[wire.keyframe_id] = wire

            call = self._stub.StreamKeyframes(requests(), metadata=self._metadata)
            events: "queue.Queue" = queue.Queue()

            def pump(call=call, events=events):
                try:
                    for m in call:
                        events.put(m)
                    events.put(None)
                except grpc.RpcError as e:
                    events.put(e)

            threading.Thread(target=pump, daemon=True).start()
            try:
                while True:
                    finished = state["exhausted"] and not pending
                    try:
                        m = events.get(timeout=follow_secs if finished else 1.0)
                    except queue.Empty:
                        if finished:
                            return
                        continue
                    if m is None:
                        if state["exhausted"] and not pending:
                            return
                        raise LoopdError(grpc.StatusCode.UNAVAILABLE,
                                         "the server ended the stream", "StreamKeyframes")
                    if isinstance(m, grpc.RpcError):
                        err = from_rpc_error(m, "StreamKeyframes")
                        if err.code not in _RETRYABLE:
                            raise err
                        lost_since = lost_since or time.monotonic()
                        if time.monotonic() - lost_since > reconnect_secs:
                            raise err
                        time.sleep(0.5)
                        break  # reopen and resend
                    lost_since = None
                    kind = m.WhichOneof("event")
                    if kind == "ack":
                        if m.ack.pose_update:
                            continue
                        pending.pop(m.ack.keyframe_id, None)
                        yield Ack(m.ack.keyframe_id, m.ack.duplicate)
                    elif kind == "rejected":
                        r = m.rejected
                        pending.pop(r.keyframe_id, None)
                        e = KeyframeRejected(status_code(r.code), r.message, r.keyframe_id,
                                             r.retry_after_ms)
                        if raise_on_reject:
                            raise e
                        yield e
                    elif kind == "loop_closed":
                        l = m.loop_closed
                        mat, scale = _sim3(l.match_from_query)
                        yield LoopClosed(l.query_keyframe_id, l.match_session_id,
                                         l.match_keyframe_id, l.inliers, l.similarity, mat, scale)
                    elif kind == "trajectory_update":
                        yield TrajectoryUpdate(Trajectory.from_wire(m.trajectory_update.trajectory))
            finally:
                done.set()
                call.cancel()


def connect(url: str, token: Optional[str] = None, ca: Optional[str] = None,
            timeout: float = 10.0) -> Client:
    """Connects to a loopd server's gRPC address.

    ``url``: ``http://host:50051`` (plain) or ``https://host:50051`` (TLS; ``ca`` = a PEM file of
    the CA that signed the server's certificate, else the system roots). ``token``: a bearer
    token (``loopd token create``). Waits up to ``timeout`` seconds for the server.
    """
    scheme, _, target = url.partition("://")
    if not target:
        scheme, target = "http", url
    if scheme == "https":
        roots = open(ca, "rb").read() if ca else None
        channel = grpc.secure_channel(target, grpc.ssl_channel_credentials(root_certificates=roots))
    elif scheme == "http":
        if ca:
            raise ValueError("a CA file was given for a plain http:// address; use https://")
        channel = grpc.insecure_channel(target)
    else:
        raise ValueError(f"{url}: expected http://host:port or https://host:port")
    try:
        grpc.channel_ready_future(channel).result(timeout=timeout)
    except grpc.FutureTimeoutError:
        channel.close()
        raise LoopdError(grpc.StatusCode.UNAVAILABLE,
                         f"no loopd server answered at {url} within {timeout} s", "connect") from None
    return Client(channel, token)
