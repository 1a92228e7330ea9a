"""Fit the degree-5 polynomial P(f) = 1 + c1 f + ... + c5 f^5 ~ 2^f on [-1/2, 1/2] for
relative error (loopd-features' `softmax_cpu::exp2`).

Iteratively reweighted least squares on a dense grid approximates the minimax (equioscillating)
fit; the constant term is pinned to 1 so that 2^0 is exact. Prints the coefficients rounded to
f32, the relative error of the fit in exact arithmetic and that of f32 Horner steps.

    python3 tools/reference/softmax/fit_exp2.py      (needs numpy)
"""

import numpy as np

DEGREE = 5

f = np.linspace(-0.5, 0.5, 20001)
y = 2.0**f
basis = np.stack([f**k for k in range(1, DEGREE + 1)], axis=1)
weights = np.ones_like(f)
for _ in range(60):
    w = weights / y
    c, *_ = np.linalg.lstsq(basis * w[:, None], (y - 1.0) * w, rcond=None)
    err = (1.0 + basis @ c - y) / y
    weights = weights * (np.abs(err) / np.abs(err).max()) ** 0.3 + 1e-12

c32 = c.astype(np.float32)
x32 = f.astype(np.float32)
p = np.float32(c32[-1])
for k in range(DEGREE - 2, -1, -1):
    p = (p * x32 + c32[k]).astype(np.float32)
p = (p * x32 + np.float32(1.0)).astype(np.float32)

print(f"max relative error, exact arithmetic: {np.abs(err).max():.3e}")
print(f"max relative error, f32 Horner:       {np.abs((p.astype(np.float64) - y) / y).max():.3e}")
for k, v in enumerate(c32, start=1):
    print(f"const C{k}: f32 = {np.format_float_positional(v)};  // shortest f32 round trip")
