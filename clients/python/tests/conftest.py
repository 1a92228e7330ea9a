"""Fixtures of the Python client's tests: a real `loopd serve` (the binary in $LOOPD_BIN) with
XFeat-VLAD loop closure on a 16-word vocabulary built here, and TUM fr1_rpy frames from
$LOOPD_SHARED/data/tum_fr1_rpy."""

import json
import os
import pathlib
import signal
import socket
import subprocess
import tempfile

import numpy as np
import pytest

SHARED = pathlib.Path(os.environ.get("LOOPD_SHARED", pathlib.Path(__file__).parents[4] / "shared"))
TUM = SHARED / "data" / "tum_fr1_rpy"
INTRINSICS = dict(fx=517.306408, fy=516.469215, cx=318.643040, cy=255.313989, width=640,
                  height=480, distortion=(0.262383, -0.953104, -0.005358, 0.002628, 1.163314))


def loopd_bin() -> str:
    b = os.environ.get("LOOPD_BIN")
    if not b or not os.access(b, os.X_OK):
        pytest.fail("set LOOPD_BIN to a built loopd binary (target/release/loopd)")
    return b


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A `loopd serve` child process on fixed ports, restartable on the same data."""

    def __init__(self, data: pathlib.Path, config: pathlib.Path):
        self.data, self.config = data, config
        self.grpc_port, self.http_port = free_port(), free_port()
        self.proc = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.grpc_port}"

    def start(self):
        self.proc = subprocess.Popen(
            [loopd_bin(), "serve", "--data-dir", str(self.data), "--config", str(self.config),
             "--grpc-addr", f"127.0.0.1:{self.grpc_port}",
             "--http-addr", f"127.0.0.1:{self.http_port}"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            env={**os.environ, "LOOPD_LOG": "warn"})
        line = self.proc.stdout.readline()
        assert json.loads(line)["event"] == "listening", line

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=30)


@pytest.fixture(scope="session")
def vocabulary(tmp_path_factory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("vocab") / "xfeat-vlad-16.safetensors"
    subprocess.run([loopd_bin(), "vocab", "build", "--backend", "xfeat-vlad", "--clusters", "16",
                    "--every", "20", "--images", str(SHARED / "data/gardens_point_walking/day_right"),
                    "--out", str(out)], check=True, env={**os.environ, "LOOPD_LOG": "warn"})
    return out


@pytest.fixture
def server(tmp_path, vocabulary):
    config = tmp_path / "loopd.toml"
    config.write_text(f"""
[pipeline]
backend = "xfeat-vlad"
vocabulary = "{vocabulary}"
temporal_exclusion = 10
temporal_exclusion_secs = 0.0
consecutive_hits = 1
query_delay = 1
[pipeline.threshold]
mode = "paper"
bootstrap = 5
""")
    s = Server(tmp_path / "data", config)
    s.start()
    yield s
    s.stop()


def read_list(path: pathlib.Path):
    out = []
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            out.append(line.split())
    return out


@pytest.fixture(scope="session")
def tum():
    """(timestamp, jpeg path, ground-truth 7-vector nearest in time) of every fr1_rpy frame."""
    gt = np.array([[float(v) for v in r] for r in read_list(TUM / "groundtruth.txt")])
    frames = []
    for ts, rel in read_list(TUM / "rgb.txt"):
        t = float(ts)
        i = int(np.argmin(np.abs(gt[:, 0] - t)))
        frames.append((t, TUM / rel, gt[i, 1:]))
    return frames
