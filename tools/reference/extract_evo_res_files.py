#!/usr/bin/env python3
"""Extract the stats and pair counts of evo's stored KITTI 00 results (evo repo test/data/res_files/*.zip,
staged in shared/data/traj_eval_vectors/evo_test_data/res_files) into a small JSON fixture for loopd-eval.

Usage: python3 tools/reference/extract_evo_res_files.py [SHARED_DIR] > crates/loopd-eval/tests/fixtures/evo_res_files_kitti00.json
Standard library only (the error arrays are .npy; only their length is read from the header).
"""
import ast
import json
import sys
import zipfile
from pathlib import Path

shared = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared")
res = shared / "data/traj_eval_vectors/evo_test_data/res_files"
out = {}
for name in ["orb_ape", "sptam_ape", "orb_rpe", "sptam_rpe"]:
    with zipfile.ZipFile(res / f"{name}.zip") as z:
        stats = json.loads(z.read("stats.json"))
        info = json.loads(z.read("info.json"))
        raw = z.read("error_array.npz")
        # .npy header: magic(6) ver(2) len(2, v1) dict
        hlen = int.from_bytes(raw[8:10], "little")
        header = ast.literal_eval(raw[10:10 + hlen].decode("latin1"))
        out[name] = {"stats": stats, "info": info, "num_pairs": int(header["shape"][0])}
json.dump(out, sys.stdout, indent=1, sort_keys=True)
print()
