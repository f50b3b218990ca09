"""Full numerical identification campaign (paper §V, Fig. 5 analogue); prints JSON.

    .venv/bin/python benchmarks/fdi.py [--faults 50] [--budget 30] [--workers 2]
        [--methods ego,ego+local,mfei+local,least-squares] [--reference independent|same]
        [--sensor-noise 0.02] [--local-budget 600] [--out benchmarks/results/fdi_independent]
        [--max-runs N]

Default protocol: independent references (another switching realisation plus 0.02 A sensor
noise, ``spec/identifiability.md`` §4), accuracy as |error|, e(k_i) (k_i* > 0.02), |error|/CRLB
(the bound of the signal each method uses) and 95 % interval coverage. ``--reference same
--out benchmarks/results/fdi`` is the paper's protocol (the model's own realisation).

Resumable: rerun the same command and the finished runs in OUT/runs.jsonl are kept (stop it any
time; ``--max-runs`` limits the new runs of one invocation so that "as many faults as fit" can
be run in slices). Writes OUT/summary.json, OUT/table.md and OUT/fig_campaign.png and prints the
summary (per method: median and IQR of e(k_i) per parameter and of δ*, median wall time, HF/LF
evaluations, speed-ups versus EGO in wall clock and HF-equivalent cost).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mfdi_core.fdi.campaign import format_table, plot_campaign, run_campaign  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", type=int, default=50)
    ap.add_argument("--budget", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--methods", default="ego,ego+local,mfei+local,least-squares")
    ap.add_argument("--reference", choices=("independent", "same"), default="independent")
    ap.add_argument("--sensor-noise", type=float, default=0.02)
    ap.add_argument("--local-observation", choices=("full", "current", "map"), default="full")
    ap.add_argument("--local-budget", type=int, default=600)
    ap.add_argument("--max-runs", type=int, default=None)
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "fdi_independent"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    run_campaign(args.out, n_faults=args.faults, methods=args.methods.split(","),
                 seed=args.seed, budget=args.budget, workers=args.workers,
                 max_runs=args.max_runs, progress=True, reference=args.reference,
                 sensor_noise=args.sensor_noise, local_observation=args.local_observation,
                 local_budget=args.local_budget)
    summary = plot_campaign(args.out)
    summary["command"] = " ".join(sys.argv)
    summary["this_invocation_s"] = time.perf_counter() - t0
    summary["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count()}
    print(format_table(summary), file=sys.stderr)
    print(json.dumps(summary, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
