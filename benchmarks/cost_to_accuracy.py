"""HF-equivalent cost and wall time of each global method to the friction accuracy target.

    .venv/bin/python benchmarks/cost_to_accuracy.py [--campaign benchmarks/results/fdi_local_50b]
        [--out benchmarks/results/cost_to_accuracy.json]

Cost to accuracy, from a finished campaign's ``runs.jsonl`` (no new runs): per fault, the
target is the looser of 2 × the bound on friction and the final friction |error| EGO reaches;
each method's cost is the HF-equivalent budget spent (and the wall time) when its best
HF-observed point first has a friction |error| within the target (the trace of the global
stage: ``[elapsed_s, spent, best δ, e(k)...]`` at each improvement of the best HF δ); faults
where EGO never gets there are left out, a method that never gets there counts as +inf. Prints
JSON: per method and bound (the measured-noise bound ``crlb_sd`` and the per-sample one
``crlb_white_sd``) the median of the per-fault ratios method / EGO, the medians of the costs,
and how many faults it did not reach.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

BASE = "ego"


def reach(trace: list[list[float]], k_true: float, target: float) -> tuple[float, float]:
    """(spent, elapsed) when the friction |error| of the best HF point is first <= target."""
    for t in trace:
        e = float(t[3])
        if np.isfinite(e) and e * k_true / 100.0 <= target:
            return float(t[1]), float(t[0])
    return np.inf, np.inf


def analyse(runs: list[dict], methods: list[str], bound: str) -> dict:
    by: dict[str, dict[int, dict]] = {}
    for r in runs:
        by.setdefault(r["method"], {})[int(r["fault"])] = r
    ego = by.get(BASE, {})
    out = {}
    for m in methods:
        cost_ratio, wall_ratio, costs, base_costs, unreached = [], [], [], [], 0
        for f, r in sorted(by.get(m, {}).items()):
            e = ego.get(f)
            if e is None or not r.get("trace") or not e.get("trace") or not e.get(bound):
                continue
            kt = float(r["k_true"][0])
            target = max(2.0 * float(e[bound][0]), abs(float(e["k_est"][0]) - kt))
            c_e, w_e = reach(e["trace"], kt, target)
            if not np.isfinite(c_e):
                continue
            c_m, w_m = reach(r["trace"], kt, target)
            unreached += int(not np.isfinite(c_m))
            cost_ratio.append(c_m / c_e)
            wall_ratio.append(w_m / w_e)
            costs.append(c_m)
            base_costs.append(c_e)
        if cost_ratio:
            out[m] = {"faults": len(cost_ratio), "unreached": unreached,
                      "cost_ratio_median": float(np.median(cost_ratio)),
                      "wall_ratio_median": float(np.median(wall_ratio)),
                      "cost_median": float(np.median(costs)),
                      "ego_cost_median": float(np.median(base_costs))}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default=os.path.join("benchmarks", "results", "fdi_local_50b"))
    ap.add_argument("--methods", default="mfei,nm-mfei")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results",
                                                  "cost_to_accuracy.json"))
    args = ap.parse_args()
    with open(os.path.join(args.campaign, "runs.jsonl"), encoding="utf-8") as fh:
        runs = [json.loads(line) for line in fh if line.strip()]
    methods = args.methods.split(",")
    doc = {"command": " ".join([".venv/bin/python", "benchmarks/cost_to_accuracy.py",
                                *sys.argv[1:]]),
           "campaign": args.campaign, "baseline": BASE,
           "target": "max(2 x bound on friction, EGO's final friction |error|)",
           "by_bound": {b: analyse(runs, methods, b) for b in ("crlb_sd", "crlb_white_sd")}}
    with open(args.out, "w", encoding="utf-8") as fh:
        fh.write(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
