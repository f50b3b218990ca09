"""Benchmark of the EMA models (issue 3): prints one JSON object.

    .venv/bin/python benchmarks/models.py [--repeats 7] [--batch 32] [--workers 2]

Figures for the default manoeuvre (0.6 s simulated): HF and LF wall time per simulation
(median of ``repeats`` after compilation / cache load), real-time factor (simulated time /
wall time), LF-to-HF cost ratio, the first-call time in this process (numba cache load, or
compilation when the cache is cold), and batch throughput of ``simulate_batch`` on
``workers`` processes versus one (pool start-up included).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mfdi_core.ema import MODEL_VERSION, get_manoeuvre, simulate, simulate_batch  # noqa: E402
from mfdi_core.sampling import scaled_lhs  # noqa: E402


def _median_wall(fidelity: str, repeats: int) -> tuple[float, float]:
    k = np.zeros(7)
    t0 = time.perf_counter()
    simulate(k, fidelity=fidelity)
    first = time.perf_counter() - t0
    walls = [simulate(k, fidelity=fidelity).wall_time_s for _ in range(repeats)]
    return statistics.median(walls), first


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)

    man = get_manoeuvre("default")
    hf_wall, hf_first = _median_wall("hf", args.repeats)
    lf_wall, lf_first = _median_wall("lf", args.repeats)
    K = scaled_lhs(args.batch, seed=0)
    batch = {}
    for workers in sorted({1, args.workers}):
        t0 = time.perf_counter()
        simulate_batch(K[:2], fidelity="hf", workers=workers)      # pool start-up + 2 runs
        small = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = simulate_batch(K, fidelity="hf", workers=workers)
        wall = time.perf_counter() - t0
        assert len(res) == args.batch
        batch[str(workers)] = {"wall_s": round(wall, 3),
                               "hf_sims_per_s": round(args.batch / wall, 2),
                               "startup_plus_2_runs_s": round(small, 3)}
    out = {
        "model_version": MODEL_VERSION,
        "manoeuvre": man.key,
        "simulated_s": man.duration_s,
        "hf": {"dt_s": 1e-6, "wall_s_median": round(hf_wall, 4),
               "real_time_factor": round(man.duration_s / hf_wall, 1),
               "first_call_s": round(hf_first, 3)},
        "lf": {"dt_s": 1e-5, "wall_s_median": round(lf_wall, 5),
               "real_time_factor": round(man.duration_s / lf_wall, 1),
               "first_call_s": round(lf_first, 3)},
        "lf_to_hf_cost_ratio": round(hf_wall / lf_wall, 1),
        "batch_hf": {"n": args.batch, "by_workers": batch,
                     "speedup": round(batch["1"]["wall_s"]
                                      / batch[str(args.workers)]["wall_s"], 2),
                     "note": "the local pool starts once (forkserver + import + numba cache "
                             "load, in startup_plus_2_runs_s) and is reused"},
        "targets": {"hf_real_time_factor_ge_10": man.duration_s / hf_wall >= 10.0,
                    "lf_cost_ratio_ge_10": hf_wall / lf_wall >= 10.0},
        "machine": {"cpus_available": len(os.sched_getaffinity(0)),
                    "load_average_1min": round(os.getloadavg()[0], 2),
                    "python": platform.python_version(), "processor": platform.machine()},
        "repeats": args.repeats,
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
