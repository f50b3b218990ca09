"""Per-iteration overhead of the Bayesian loop (GP fit + acquisition) versus N observations.

    .venv/bin/python benchmarks/overhead.py [--n 25,50,100,200] [--reps 3]

For each N, a 7-D two-level data set (LF:HF = 2:1, a smooth test function standing in for δ)
is fitted by the joint AR1 MF-GP exactly as one loop iteration does — warm start from the
previous θ (``warm``) and, every ``restart_every`` iterations, two extra random restarts
(``full``) — and the acquisition of each method is maximised once. Prints JSON with median
seconds per operation.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from threadpoolctl import threadpool_limits  # noqa: E402

from mfdi_core.bayes.loop import MFBO  # noqa: E402
from mfdi_core.bayes.mfgp import AR1MFGP  # noqa: E402


def f_hi(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum((x - 0.3) ** 2, axis=1)) + 0.1 * np.sin(10 * x[:, 0])


def f_lo(x: np.ndarray) -> np.ndarray:
    return 0.8 * f_hi(x) + 0.2 * x[:, 1]


def measure(n: int, reps: int, d: int = 7) -> dict[str, float]:
    rng = np.random.default_rng(n)
    n_lf = (2 * n) // 3
    x = rng.random((n, d))
    lev = np.r_[np.zeros(n_lf, int), np.ones(n - n_lf, int)]
    y = np.where(lev == 0, f_lo(x), f_hi(x))
    out: dict[str, list[float]] = {k: [] for k in ("fit_full_s", "fit_warm_s", "ego_acq_s",
                                                   "mfei_acq_s", "nm_mfei_acq_s")}
    theta = AR1MFGP(2, fit_noise=True, seed=0).fit(x, lev, y, n_restarts=2).theta
    for r in range(reps):
        t = time.perf_counter()
        m = AR1MFGP(2, fit_noise=True, seed=r).fit(x, lev, y, warm_start=theta, n_restarts=2)
        out["fit_full_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        m = AR1MFGP(2, fit_noise=True, seed=r).fit(x, lev, y, warm_start=theta, n_restarts=0,
                                                   maxiter=30)
        out["fit_warm_s"].append(time.perf_counter() - t)
        for method, key in (("mfei", "mfei_acq_s"), ("nm-mfei", "nm_mfei_acq_s")):
            opt = MFBO([f_lo, f_hi], np.tile([[0.0, 1.0]], (d, 1)), method=method, budget=1e9,
                       costs=[0.06, 1.0], seed=r, fit_noise=True)
            opt.X, opt.lev, opt.y = x, lev, y
            t = time.perf_counter()
            opt._select(m, 1)
            out[key].append(time.perf_counter() - t)
        top = lev == 1
        m1 = AR1MFGP(1, fit_noise=True, seed=r).fit(x[top], np.zeros(top.sum(), int), y[top],
                                                    n_restarts=0, maxiter=30)
        opt = MFBO([f_hi], np.tile([[0.0, 1.0]], (d, 1)), method="ego", budget=1e9, seed=r,
                   fit_noise=True)
        opt.X, opt.lev, opt.y = x[top], np.zeros(top.sum(), int), y[top]
        t = time.perf_counter()
        opt._select(m1, 1)
        out["ego_acq_s"].append(time.perf_counter() - t)
    return {"n": n, **{k: float(np.median(v)) for k, v in out.items()}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="25,50,100,200")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    with threadpool_limits(limits=1, user_api="blas"):
        rows = [measure(int(n), args.reps) for n in args.n.split(",")]
    print(json.dumps({"overhead_vs_n": rows, "note": "seconds per loop iteration operation; "
                      "EGO fits only the HF third of the points"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
