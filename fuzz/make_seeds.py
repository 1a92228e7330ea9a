#!/usr/bin/env python3
"""Seed inputs of the fuzz targets (run once; cargo fuzz grows and `cmin` minimises the corpus).

Writes fuzz/corpus/<target>/seed-* : a TUM fr1_rpy frame scaled to the fuzz session's 64x48 as JPEG
and PNG, a 16-bit depth PNG, Keyframe and StreamKeyframesRequest messages (protobuf encoded by
hand, field numbers from proto/loopd/v1/keyframes.proto), HTTP bodies, the default configuration
and a bearer value. Needs Pillow (the reference venv has it).
    ~/.venvs/loopd-ref/bin/python fuzz/make_seeds.py
"""
import io
import os
import struct
import sys
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parent
SHARED = Path(os.environ.get("LOOPD_SHARED", ROOT.parent.parent / "shared")) / "data"


def varint(n):
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field(num, wire, payload):
    key = varint((num << 3) | wire)
    if wire == 2:
        return key + varint(len(payload)) + payload
    return key + payload


def f64(num, x):
    return field(num, 1, struct.pack("<d", x))


def u64(num, x):
    return field(num, 0, varint(x))


def msg(num, body):
    return field(num, 2, body)


def pose(num, t, q):
    return msg(num, b"".join(f64(i + 1, v) for i, v in enumerate(list(t) + list(q))))


def write(target, name, data):
    d = ROOT / "corpus" / target
    d.mkdir(parents=True, exist_ok=True)
    (d / f"seed-{name}").write_bytes(data)


def main():
    frame = sorted((SHARED / "tum_fr1_rpy" / "rgb").glob("*.jpg"))[0]
    img = Image.open(frame).convert("RGB").resize((64, 48))
    jpg, png, gray = io.BytesIO(), io.BytesIO(), io.BytesIO()
    img.save(jpg, "JPEG", quality=80)
    img.save(png, "PNG")
    Image.new("I;16", (64, 48), 5000).save(gray, "PNG")
    jpg, png, gray = jpg.getvalue(), png.getvalue(), gray.getvalue()
    write("image", "jpeg", jpg)
    write("image", "png", png)
    write("depth_image", "png16", gray)
    write("depth_image", "png8", png)

    t, q = (1.2989, 0.688, 1.5734), (0.6817, 0.5533, -0.0180, -0.4784)
    base = field(1, 2, b"s") + u64(2, 7) + f64(3, 1305031229.528748) + field(4, 2, jpg) + pose(5, t, q)
    point = struct.pack("<f", 10.0), struct.pack("<f", 20.0), struct.pack("<f", 0.5)
    dp = b"".join(field(i + 1, 5, v) for i, v in enumerate(point))
    sparse = base + msg(6, msg(1, dp) + msg(1, dp))
    depth = base + msg(7, field(1, 2, gray) + f64(2, 5000.0))
    for name, m in [("plain", base), ("sparse", sparse), ("depth", depth)]:
        write("keyframe_message", name, m)
    write("stream_message", "keyframe", msg(1, base))
    write("stream_message", "pose_update", msg(2, field(1, 2, b"s") + u64(2, 7) + pose(3, t, q)))
    write("stream_message", "attach", msg(3, field(1, 2, b"s")))
    update = u64(2, 7) + pose(3, t, q) + u64(4, 1) + f64(5, 0.5)
    write("stream_message", "pose_batch", msg(4, field(1, 2, b"s") + u64(2, 1) + msg(3, update) + msg(3, update)))

    import base64
    import json
    b64 = base64.b64encode(jpg).decode()
    bodies = {
        "session": {"name": "demo", "map": "lab", "intrinsics": {"fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3, "distortion": [], "width": 640, "height": 480}},
        "keyframe": {"keyframe_id": 0, "timestamp": 1.5, "image_base64": b64, "world_from_camera": {"translation": list(t), "rotation_xyzw": list(q)}, "sparse_depth": [{"u": 1.0, "v": 2.0, "inverse_depth": 0.5}]},
        "query": {"map": "lab", "image_base64": b64, "top_k": 3, "verify": True},
        "token": {"name": "r", "role": "robot", "maps": ["lab"], "expires_in_secs": 86400},
    }
    for name, b in bodies.items():
        write("http_json", name, json.dumps(b).encode())
    write("config", "defaults", (ROOT.parent / "deploy" / "loopd.toml").read_bytes())
    write("config", "small", b'[server]\ngrpc_addr = "0.0.0.0:50051"\n[server.tls]\ncert = "c.pem"\nkey = "k.pem"\n[pipeline]\nbackend = "none"\n')
    write("bearer", "token", b"Bearer loopd_0123456789ab_" + b"0123456789abcdef" * 4)
    write("bearer", "basic", b"Basic dXNlcjpwYXNz")


if __name__ == "__main__":
    sys.exit(main())
