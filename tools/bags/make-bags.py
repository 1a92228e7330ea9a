#!/usr/bin/env python3
"""Writes TUM fr1_rpy frames as ROS 1 and ROS 2 bags with the PyPI package `rosbags` (an
implementation independent of loopd's readers), for loopd-client's bag tests.

    make-bags.py DATASET OUT [--frames N]

DATASET is the TUM RGB-D folder (rgb.txt, depth.txt, groundtruth.txt, camera.txt); OUT a folder
that must not exist. Written there:

    fr1_rpy.bag             ROS 1, lz4-compressed chunks
    fr1_rpy_db3/            ROS 2, sqlite3 storage (metadata.yaml + fr1_rpy_db3.db3)
    fr1_rpy_mcap/           ROS 2, mcap storage (metadata.yaml + fr1_rpy_mcap.mcap)
    expected/frames.txt     `index sec nsec jpeg_path` of each frame written
    expected/NNNN.rgb       the frame's pixels as decoded here (Pillow), row-major RGB, no padding
    expected/NNNN.gray      its ITU-R 601 luma as written to the mono8 topic
    expected/NNNN.depth     the nearest depth map's raw uint16 values (little-endian)

Topics, every frame (header.stamp = the rgb.txt timestamp, exact to the nanosecond):

    /camera/rgb/image_color           sensor_msgs/Image rgb8
    /camera/rgb/image_bgr             sensor_msgs/Image bgr8
    /camera/rgb/image_mono            sensor_msgs/Image mono8, rows padded to 648 bytes (step)
    /camera/rgb/image_color/compressed  sensor_msgs/CompressedImage, the JPEG file's bytes
    /camera/depth/image               sensor_msgs/Image 16UC1 (TUM's units, 5000 per metre)
    /camera/depth/image_float         sensor_msgs/Image 32FC1 (metres)
    /camera/rgb/camera_info           sensor_msgs/CameraInfo (camera.txt, plumb_bob)
and the ground truth, every sample in the frames' time span (world_from_camera):
    /camera/pose                      geometry_msgs/PoseStamped
    /odom                             nav_msgs/Odometry
    /tf                               tf2_msgs/TFMessage, world -> camera_rgb_optical_frame
"""

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image as PilImage
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

STEP_MONO = 648


def read_list(path):
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        out.append((parts[0], parts[1:]))
    return out


def stamp_of(text):
    """sec, nanosec of a decimal seconds string, exactly."""
    sec, _, frac = text.partition(".")
    return int(sec), int((frac + "000000000")[:9])


def read_camera(path):
    vals = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        k, v = line.split()[:2]
        vals[k] = float(v)
    return vals


def messages(store, dataset, n_frames):
    """Yields (topic, msgtype, timestamp_ns, message) in time order, and writes nothing."""
    if "tf2_msgs/msg/TFMessage" not in store.types:
        # ROS 1's message store in rosbags has no tf2_msgs; its definition is one line.
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                          "tf2_msgs/msg/TFMessage"))
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    frames = read_list(dataset / "rgb.txt")[:n_frames]
    depths = [(float(t), p[0]) for t, p in read_list(dataset / "depth.txt")]
    cam = read_camera(dataset / "camera.txt")
    width, height = int(cam["width"]), int(cam["height"])

    ros1 = "seq" in Header.__dataclass_fields__

    def header(sec, nsec, frame_id):
        extra = {"seq": 0} if ros1 else {}
        return Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id, **extra)

    def caps(**kw):
        # ROS 1's CameraInfo spells its matrices D, K, R, P.
        return {(k.upper() if ros1 and len(k) == 1 else k): v for k, v in kw.items()}

    def image(sec, nsec, enc, data, step, frame="camera_rgb_optical_frame"):
        h, w = height, width
        return T["sensor_msgs/msg/Image"](
            header=header(sec, nsec, frame), height=h, width=w, encoding=enc,
            is_bigendian=0, step=step, data=np.frombuffer(data, dtype=np.uint8))

    out = []
    expected = []
    for i, (ts, rest) in enumerate(frames):
        sec, nsec = stamp_of(ts)
        ns = sec * 10**9 + nsec
        jpeg = dataset / rest[0]
        rgb = np.asarray(PilImage.open(jpeg).convert("RGB"))
        gray = np.asarray(PilImage.open(jpeg).convert("RGB").convert("L"))
        t = float(ts)
        dt, dpath = min(depths, key=lambda d: abs(d[0] - t))
        depth = np.asarray(PilImage.open(dataset / dpath)).astype("<u2")
        assert depth.shape == (height, width), depth.shape
        expected.append((i, sec, nsec, rest[0], rgb, gray, depth))
        mono = np.zeros((height, STEP_MONO), np.uint8)
        mono[:, :width] = gray
        out.append(("/camera/rgb/image_color", "sensor_msgs/msg/Image", ns,
                    image(sec, nsec, "rgb8", rgb.tobytes(), 3 * width)))
        out.append(("/camera/rgb/image_bgr", "sensor_msgs/msg/Image", ns,
                    image(sec, nsec, "bgr8", rgb[:, :, ::-1].copy().tobytes(), 3 * width)))
        out.append(("/camera/rgb/image_mono", "sensor_msgs/msg/Image", ns,
                    image(sec, nsec, "mono8", mono.tobytes(), STEP_MONO)))
        out.append(("/camera/rgb/image_color/compressed", "sensor_msgs/msg/CompressedImage", ns,
                    T["sensor_msgs/msg/CompressedImage"](
                        header=header(sec, nsec, "camera_rgb_optical_frame"), format="jpeg",
                        data=np.frombuffer(jpeg.read_bytes(), dtype=np.uint8))))
        out.append(("/camera/depth/image", "sensor_msgs/msg/Image", ns,
                    image(sec, nsec, "16UC1", depth.tobytes(), 2 * width)))
        out.append(("/camera/depth/image_float", "sensor_msgs/msg/Image", ns,
                    image(sec, nsec, "32FC1", (depth.astype("<f4") / 5000.0).tobytes(), 4 * width)))
        k = [cam["fx"], 0.0, cam["cx"], 0.0, cam["fy"], cam["cy"], 0.0, 0.0, 1.0]
        p = [cam["fx"], 0.0, cam["cx"], 0.0, 0.0, cam["fy"], cam["cy"], 0.0, 0.0, 0.0, 1.0, 0.0]
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                      do_rectify=False)
        out.append(("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo", ns,
                    T["sensor_msgs/msg/CameraInfo"](
                        header=header(sec, nsec, "camera_rgb_optical_frame"), height=height,
                        width=width, distortion_model="plumb_bob", binning_x=0, binning_y=0,
                        roi=roi, **caps(
                            d=np.array([cam["k1"], cam["k2"], cam["p1"], cam["p2"], cam["k3"]]),
                            k=np.array(k), r=np.eye(3).reshape(9), p=np.array(p)))))
    t0, t1 = float(frames[0][0]) - 0.05, float(frames[-1][0]) + 0.05
    Point, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    for ts, v in read_list(dataset / "groundtruth.txt"):
        if not t0 <= float(ts) <= t1:
            continue
        sec, nsec = stamp_of(ts)
        ns = sec * 10**9 + nsec
        tx, ty, tz, qx, qy, qz, qw = map(float, v)
        pose = T["geometry_msgs/msg/Pose"](position=Point(x=tx, y=ty, z=tz),
                                           orientation=Quat(x=qx, y=qy, z=qz, w=qw))
        out.append(("/camera/pose", "geometry_msgs/msg/PoseStamped", ns,
                    T["geometry_msgs/msg/PoseStamped"](header=header(sec, nsec, "world"),
                                                       pose=pose)))
        cov = np.zeros(36)
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=cov)
        out.append(("/odom", "nav_msgs/msg/Odometry", ns, T["nav_msgs/msg/Odometry"](
            header=header(sec, nsec, "world"), child_frame_id="camera_rgb_optical_frame",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=twist)))
        tf = T["geometry_msgs/msg/TransformStamped"](
            header=header(sec, nsec, "world"), child_frame_id="camera_rgb_optical_frame",
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=tx, y=ty, z=tz),
                rotation=Quat(x=qx, y=qy, z=qz, w=qw)))
        out.append(("/tf", "tf2_msgs/msg/TFMessage", ns, T["tf2_msgs/msg/TFMessage"](
            transforms=[tf])))
    out.sort(key=lambda m: m[2])
    return out, expected


def write_ros1(path, dataset, n):
    store = get_typestore(Stores.ROS1_NOETIC)
    msgs, _ = messages(store, dataset, n)
    w = Writer1(path)
    w.set_compression(Writer1.CompressionFormat.LZ4)
    with w:
        conns = {}
        for topic, msgtype, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], ns, store.serialize_ros1(msg, msgtype))


def write_ros2(path, dataset, n, plugin):
    store = get_typestore(Stores.ROS2_HUMBLE)
    msgs, expected = messages(store, dataset, n)
    with Writer2(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, msgtype, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], ns, store.serialize_cdr(msg, msgtype))
    return expected


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, default=24)
    a = ap.parse_args()
    if a.out.exists():
        sys.exit(f"{a.out} exists; remove it first")
    tmp = a.out.with_name(a.out.name + ".partial")
    if tmp.exists():
        import shutil
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    write_ros1(tmp / "fr1_rpy.bag", a.dataset, a.frames)
    write_ros2(tmp / "fr1_rpy_db3", a.dataset, a.frames, StoragePlugin.SQLITE3)
    expected = write_ros2(tmp / "fr1_rpy_mcap", a.dataset, a.frames, StoragePlugin.MCAP)
    exp = tmp / "expected"
    exp.mkdir()
    lines = []
    for i, sec, nsec, jpeg, rgb, gray, depth in expected:
        (exp / f"{i:04}.rgb").write_bytes(rgb.tobytes())
        (exp / f"{i:04}.gray").write_bytes(gray.tobytes())
        (exp / f"{i:04}.depth").write_bytes(depth.tobytes())
        lines.append(f"{i} {sec} {nsec} {jpeg}\n")
    (exp / "frames.txt").write_text("".join(lines))
    tmp.rename(a.out)
    print(f"wrote {len(expected)} frames as ROS 1 and ROS 2 (db3, mcap) bags to {a.out}")


if __name__ == "__main__":
    main()
