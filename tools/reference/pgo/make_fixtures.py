#!/usr/bin/env python3
"""Writes crates/loopd-geometry/tests/fixtures/gtsam_pgo.json: GTSAM's initial and final error
(½ Σ rᵀΩr, prior on the first pose included) and iterations of Levenberg–Marquardt with default
parameters on the standard g2o benchmarks (see gtsam_lm.py), which tests/g2o_gtsam.rs compares
loopd's optimiser with. Times are left out (they belong to the bench, in one run with loopd's).

Usage: make_fixtures.py [SHARED]   (default ../shared; needs gtsam in the reference venv)
Run once: ~/.venvs/loopd-ref/bin/python tools/reference/pgo/make_fixtures.py /work/shared
"""
import importlib.metadata
import json
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
from gtsam_lm import solve  # noqa: E402

FILES = ["smallGrid3D", "parking-garage", "sphere2500", "torus3D"]


def main():
    shared = sys.argv[1] if len(sys.argv) > 1 else "../shared"
    out = {"gtsam": importlib.metadata.version("gtsam"), "files": {}}
    for name in FILES:
        graph, initial, result, iterations, _ = solve(os.path.join(shared, "data/pgo_g2o", name + ".g2o"), 1)
        out["files"][name] = {
            "initial_error": graph.error(initial),
            "final_error": graph.error(result),
            "iterations": iterations,
        }
        print(name, out["files"][name], flush=True)
    path = os.path.join(os.path.dirname(__file__), "../../../crates/loopd-geometry/tests/fixtures/gtsam_pgo.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
