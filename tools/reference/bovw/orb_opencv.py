"""OpenCV ORB reference for loopd-bovw's parity test.

Runs `cv2.ORB_create()` (defaults: 500 features, scale 1.2, 8 levels, edge 31, FAST 20, Harris,
patch 31) on Gardens Point images, the way DPV-SLAM's DPRetrieval calls it (on the BGR image,
OpenCV converts to gray itself), and writes keypoints and descriptors as JSON.

Usage (reference venv, has opencv-python):
    ~/.venvs/loopd-ref/bin/python tools/reference/bovw/orb_opencv.py \
        --shared /work/shared --out crates/loopd-bovw/tests/fixtures/orb_opencv.json
"""

import argparse
import json
import pathlib

import cv2

IMAGES = ["gardens_point_walking/day_left/Image050.jpg", "gardens_point_walking/night_right/Image120.jpg"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", default="/work/shared")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    out = {"opencv": cv2.__version__, "params": "cv2.ORB_create() defaults", "images": []}
    for rel in IMAGES:
        img = cv2.imread(str(pathlib.Path(args.shared) / "data" / rel), cv2.IMREAD_COLOR)
        orb = cv2.ORB_create()
        kps, des = orb.detectAndCompute(img, None)
        out["images"].append(
            {
                "path": rel,
                "width": img.shape[1],
                "height": img.shape[0],
                "keypoints": [
                    [round(k.pt[0], 3), round(k.pt[1], 3), k.octave, round(k.angle, 4), float(k.response), k.size]
                    for k in kps
                ],
                "descriptors": [d.tobytes().hex() for d in des],
            }
        )
    pathlib.Path(args.out).write_text(json.dumps(out))


if __name__ == "__main__":
    main()
