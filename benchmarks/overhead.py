"""Per-iteration overhead of the Bayesian loop (model + acquisition) versus N observations.

    .venv/bin/python benchmarks/overhead.py [--n 50,200,500] [--reps 5] [--loop-iters 15]
        [--out benchmarks/results/overhead.json]

For each N, a 7-D two-level data set (like the FDI problem: LF:HF = 2:1 points, a smooth
test function standing in for δ, noise estimated as the Diagnoser does) is modelled by the
joint AR1 MF-GP, and every operation of one loop iteration is timed (median of ``--reps``):

* ``update_s`` — :meth:`AR1MFGP.update` with one new point (block Cholesky extension, θ fixed);
* ``refit_warm_s`` — θ by MLE from the previous θ, one L-BFGS-B run (≤ 30 iterations);
* ``refit_full_s`` — warm start plus one random restart (≤ 100 iterations), as the loop's full
  refit; ``refit_cold_s`` — three random restarts, no warm start (the first fit of a run);
* ``acq_s`` per method — one acquisition maximisation (``MFBO._select``) with the loop's
  default settings (EGO: on the HF third of the points with an HF-only GP).

``per_iteration_s`` is the amortised cost with the loop's schedule (``mfdi_core.bayes.loop``):
``acq + update + refit_warm / w + refit_full / f`` with a warm refit every w = max(1, 0.1 N)
iterations and a full one every f = N (1 − 1/2) iterations (restart growth 2). ``loop`` runs
the real loop from an N-point initial design for ``--loop-iters`` iterations and reports the
median and mean of the recorded per-iteration overhead (fit + acquisition), first iteration
(a cold fit) excluded. The load average (``os.getloadavg()``) before and after is recorded: the
machine is shared, so timings are noisy.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from threadpoolctl import threadpool_limits  # noqa: E402

from mfdi_core.bayes.loop import MFBO  # noqa: E402
from mfdi_core.bayes.mfgp import AR1MFGP  # noqa: E402

D = 7
COSTS = [0.06, 1.0]
BOUNDS = np.tile([[0.0, 1.0]], (D, 1))


def f_hi(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum((x - 0.3) ** 2, axis=1)) + 0.1 * np.sin(10 * x[:, 0])


def f_lo(x: np.ndarray) -> np.ndarray:
    return 0.8 * f_hi(x) + 0.2 * x[:, 1]


def _data(n: int, d: int = D) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(n)
    n_lf = (2 * n) // 3
    x = rng.random((n, d))
    lev = np.r_[np.zeros(n_lf, int), np.ones(n - n_lf, int)]
    return x, lev, np.where(lev == 0, f_lo(x), f_hi(x))


def _median_time(fn, reps: int) -> float:
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def measure(n: int, reps: int) -> dict[str, float]:
    x, lev, y = _data(n)
    theta = AR1MFGP(2, fit_noise=True, seed=0).fit(x, lev, y, n_restarts=2).theta
    out: dict[str, float] = {"n": n}
    # rank-1 update: successive one-point updates of a model fitted on the first n - reps points
    m = AR1MFGP(2, fit_noise=True, seed=0).fit(x[: n - reps], lev[: n - reps], y[: n - reps],
                                              theta=theta)
    ts = []
    for i in range(n - reps, n):
        t = time.perf_counter()
        m.update(x[i:i + 1], lev[i:i + 1], y[i:i + 1])
        ts.append(time.perf_counter() - t)
    out["update_s"] = float(np.median(ts))
    out["refit_warm_s"] = _median_time(lambda: AR1MFGP(2, fit_noise=True, seed=1).fit(
        x, lev, y, warm_start=theta, n_restarts=0, maxiter=30), reps)
    out["refit_full_s"] = _median_time(lambda: AR1MFGP(2, fit_noise=True, seed=1).fit(
        x, lev, y, warm_start=theta, n_restarts=1, maxiter=100), max(1, reps // 2))
    out["refit_cold_s"] = _median_time(lambda: AR1MFGP(2, fit_noise=True, seed=1).fit(
        x, lev, y, n_restarts=3, maxiter=100), 1)
    model = AR1MFGP(2, fit_noise=True, seed=0).fit(x, lev, y, theta=theta)
    for method in ("mfei", "nm-mfei"):
        opt = MFBO([f_lo, f_hi], BOUNDS, method=method, budget=1e9, costs=COSTS, seed=0,
                   fit_noise=True)
        opt.X, opt.lev, opt.y = x, lev, y
        opt._select(model, 1)  # fills the carried-over candidates, as in a running loop
        out[f"acq_{method}_s"] = _median_time(lambda opt=opt: opt._select(model, 1), reps)
    top = lev == 1
    m1 = AR1MFGP(1, fit_noise=True, seed=0).fit(x[top], np.zeros(top.sum(), int), y[top],
                                                n_restarts=1)
    opt = MFBO([f_hi], BOUNDS, method="ego", budget=1e9, seed=0, fit_noise=True)
    opt.X, opt.lev, opt.y = x[top], np.zeros(top.sum(), int), y[top]
    opt._select(m1, 1)
    out["acq_ego_s"] = _median_time(lambda: opt._select(m1, 1), reps)
    opt = MFBO([f_lo, f_hi], BOUNDS, method="mfei", budget=1e9)
    w = max(1.0, opt.refit_growth * n)
    f = n * (1.0 - 1.0 / opt.restart_growth)
    model_s = out["update_s"] + out["refit_warm_s"] / w + out["refit_full_s"] / f
    out["model_per_iteration_s"] = model_s
    for method in ("ego", "mfei", "nm-mfei"):
        out[f"per_iteration_{method}_s"] = out[f"acq_{method}_s"] + model_s
    return out


def loop_segment(n: int, iters: int) -> dict[str, dict[str, float]]:
    """The real loop from an n-point initial design: per-iteration overhead (fit + acquisition)."""
    res: dict[str, dict[str, float]] = {}
    for method in ("ego", "mfei", "nm-mfei"):
        objs = [f_hi] if method == "ego" else [f_lo, f_hi]
        n_init = [n] if method == "ego" else [(2 * n) // 3, n - (2 * n) // 3]
        r = MFBO(objs, BOUNDS, method=method, budget=1e9, costs=None if method == "ego" else
                 COSTS, seed=0, fit_noise=True, n_init=n_init, max_iter=iters + 1).run()
        ov = r.overhead[1:]
        tot = np.array([o["fit_s"] + o["acq_s"] for o in ov])
        res[method] = {"iterations": len(ov), "n_first": ov[0]["n"] if ov else n,
                       "median_s": float(np.median(tot)), "mean_s": float(np.mean(tot)),
                       "max_s": float(np.max(tot)),
                       "model_steps": {k: sum(o.get("model") == k for o in ov)
                                       for k in ("update", "warm", "full")}}
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="50,200,500")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--loop-iters", type=int, default=15)
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "overhead.json"))
    args = ap.parse_args()
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rows, loops = [], {}
    with threadpool_limits(limits=1, user_api="blas"):
        for n in (int(v) for v in args.n.split(",")):
            rows.append(measure(n, args.reps))
            if args.loop_iters > 0:
                loops[str(n)] = loop_segment(n, args.loop_iters)
            print(json.dumps(rows[-1]), file=sys.stderr)
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, check=False).stdout.strip()
    except OSError:
        commit = ""
    summary = {"command": " ".join(["benchmarks/overhead.py", *sys.argv[1:]]),
               "commit": commit, "dimension": D, "overhead_vs_n": rows, "loop": loops,
               "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg()),
               "cpus": os.cpu_count(), "python": platform.python_version(),
               "wall_s": time.perf_counter() - t0,
               "note": "seconds; medians of --reps; per_iteration_* amortise the refits with "
                       "the loop's schedule; loop.* is the real loop's recorded overhead"}
    text = json.dumps(summary, indent=2)
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
