#!/usr/bin/env python3
"""Run evo_rpe with --all_pairs on evo's own test trajectories (staged in
shared/data/traj_eval_vectors) and write the stats and pair counts as a fixture for loopd-eval's
`tests/evo_parity.rs`, in the schema of traj_eval_vectors/expected/expected_results.json.

Usage (evo 1.38.1 in the reference venv):
  ~/.venvs/loopd-ref/bin/python tools/reference/evo_all_pairs.py [SHARED_DIR] \
      > crates/loopd-eval/tests/fixtures/evo_all_pairs.json
"""
import json
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

shared = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared")
base = shared / "data/traj_eval_vectors"
bindir = Path(sys.executable).parent
T = "evo_test_data"
CASES = {
    "kitti00_orb_rpe_trans_10m_all": f"evo_rpe kitti {T}/KITTI_00_gt.txt {T}/KITTI_00_ORB.txt --delta 10 --delta_unit m --all_pairs",
    "kitti00_sptam_rpe_trans_100m_all_tol": f"evo_rpe kitti {T}/KITTI_00_gt.txt {T}/KITTI_00_SPTAM.txt --delta 100 --delta_unit m --all_pairs --delta_tol 0.02",
    "tum_fr2desk_orb_rpe_rot_10f_all": f"evo_rpe tum {T}/fr2_desk_groundtruth.txt {T}/fr2_desk_ORB.txt --pose_relation angle_deg --delta 10 --delta_unit f --all_pairs",
    "tum_fr1xyz_rgbdslam_rpe_trans_5f_all_se3": f"evo_rpe tum {T}/freiburg1_xyz-groundtruth.txt {T}/freiburg1_xyz-rgbdslam.txt -a --delta 5 --delta_unit f --all_pairs",
    "tum_fr2desk_orbkfmono_rpe_rot_8f_all_sim3": f"evo_rpe tum {T}/fr2_desk_groundtruth.txt {T}/fr2_desk_ORB_kf_mono.txt -as --pose_relation angle_deg --delta 8 --delta_unit f --all_pairs",
}
out = {"computed_with_evo_1.38.1_all_pairs": {}}
with tempfile.TemporaryDirectory() as tmp:
    for name, cmd in CASES.items():
        toks = cmd.split()
        res = Path(tmp) / f"{name}.zip"
        subprocess.run([str(bindir / toks[0]), *toks[1:], "--save_results", str(res), "--no_warnings"],
                       cwd=base, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "MPLBACKEND": "Agg"})
        with zipfile.ZipFile(res) as z:
            stats = json.loads(z.read("stats.json"))
            with z.open("error_array.npy") as f:
                n = int(np.load(f).shape[0])
        out["computed_with_evo_1.38.1_all_pairs"][name] = {"command": cmd, "stats": stats, "num_pairs": n}
json.dump(out, sys.stdout, indent=1, sort_keys=True)
print()
