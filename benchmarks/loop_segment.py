"""The same real-loop segment on any checkout (before/after comparisons of the loop overhead).

    .venv/bin/python benchmarks/loop_segment.py ROOT [N] > out.json

ROOT is a checkout of this repository (e.g. a ``git worktree`` of an older commit); the script
imports ``mfdi_core`` from there, starts :class:`MFBO` from an N-point 7-D initial design
(2:1 LF:HF for the MF methods, noise fitted as the Diagnoser does, BLAS on one thread), runs 21
iterations and prints the mean/median per-iteration overhead (fit + acquisition) of the last
20 (the first, a cold fit, is excluded) with the load average before and after. Works with the
loop before its overhead cuts (94bf101: overhead records with the same ``fit_s``/``acq_s``).
"""
from __future__ import annotations

import json
import os
import sys


def main() -> int:
    root = os.path.abspath(sys.argv[1])
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 200
    sys.path.insert(0, root)
    import subprocess

    import numpy as np
    from threadpoolctl import threadpool_limits

    from mfdi_core.bayes.loop import MFBO

    d = 7
    bounds = np.tile([[0.0, 1.0]], (d, 1))

    def f_hi(x: np.ndarray) -> np.ndarray:
        return np.sqrt(np.sum((x - 0.3) ** 2, axis=1)) + 0.1 * np.sin(10 * x[:, 0])

    def f_lo(x: np.ndarray) -> np.ndarray:
        return 0.8 * f_hi(x) + 0.2 * x[:, 1]

    commit = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True, check=False).stdout.strip()
    out: dict = {"command": " ".join(["benchmarks/loop_segment.py", *sys.argv[1:]]),
                 "root_commit": commit, "n": n, "loadavg_before": list(os.getloadavg())}
    with threadpool_limits(limits=1, user_api="blas"):
        for method in ("ego", "mfei", "nm-mfei"):
            objs = [f_hi] if method == "ego" else [f_lo, f_hi]
            n_init = [n] if method == "ego" else [(2 * n) // 3, n - (2 * n) // 3]
            r = MFBO(objs, bounds, method=method, budget=1e9,
                     costs=None if method == "ego" else [0.06, 1.0], seed=0, fit_noise=True,
                     n_init=n_init, max_iter=21).run()
            ov = r.overhead[1:]
            tot = [o["fit_s"] + o["acq_s"] for o in ov]
            out[method] = {"iterations": len(ov), "median_s": float(np.median(tot)),
                           "mean_s": float(np.mean(tot)),
                           "fit_mean_s": float(np.mean([o["fit_s"] for o in ov])),
                           "acq_mean_s": float(np.mean([o["acq_s"] for o in ov]))}
    out["loadavg_after"] = list(os.getloadavg())
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
