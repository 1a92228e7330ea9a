"""NumPy reference for crates/loopd-index/benches/index_query.rs: exact inner-product top-k as
AnyLoc does it with faiss IndexFlatIP (here `X @ q` + argpartition, BLAS threads as set by the
environment). Prints median single-query latency and a 64-query batch.

    ~/.venvs/loopd-ref/bin/python tools/reference/index/numpy_flat_ip.py --n 1000000 --dim 512
"""

import argparse
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--dim", type=int, default=512)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--queries", type=int, default=20)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    x = rng.random((args.n, args.dim), dtype=np.float32)
    q = rng.random((max(args.queries, 64), args.dim), dtype=np.float32)
    times = []
    for i in range(args.queries):
        t = time.perf_counter()
        s = x @ q[i]
        top = np.argpartition(-s, args.k)[: args.k]
        top = top[np.argsort(-s[top])]
        times.append(time.perf_counter() - t)
    t = time.perf_counter()
    s = x @ q[:64].T
    top = np.argpartition(-s, args.k, axis=0)[: args.k]
    batch = time.perf_counter() - t
    print(
        f"numpy {np.__version__} N={args.n} dim={args.dim}: single query median {1e3 * sorted(times)[len(times) // 2]:.2f} ms, "
        f"batch 64 {1e3 * batch:.1f} ms ({1e3 * batch / 64:.2f} ms/query)"
    )


if __name__ == "__main__":
    main()
