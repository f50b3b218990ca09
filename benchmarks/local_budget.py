"""Accuracy and wall time of the full-signal local stage against its HF-run budget.

    .venv/bin/python benchmarks/local_budget.py [--faults 12]
        [--runs 800=benchmarks/results/fdi_local_50b 500=... 300=...]
        [--out benchmarks/results/local_budget_12/summary.json]

Each ``BUDGET=DIR`` is a campaign directory of ``benchmarks/fdi.py`` with the default method
(``nm-mfei+local``, global budget 30, independent references, 0.02 A) and ``--local-budget
BUDGET``; the first ``--faults`` faults of each (the same scaled-LHS faults and references:
seed 0, 50-fault design) are compared. Per budget: median wall and model time per fault, HF
runs (global + local), median e(k_i) [%], |error|/CRLB (the measured bound of the campaign),
95 % coverage of k1–k6 and median χ²/ν. Prints JSON and writes it to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
METHOD = "nm-mfei+local"
DEFAULT_RUNS = ["800=benchmarks/results/fdi_local_50b",
                "500=benchmarks/results/local_budget_12/b500",
                "300=benchmarks/results/local_budget_12/b300"]


def _runs(directory: Path, faults: int) -> list[dict[str, Any]]:
    with open(directory / "runs.jsonl") as fh:
        rows = [json.loads(line) for line in fh if line.strip()]
    rows = [r for r in rows if r["method"] == METHOD and r["fault"] < faults]
    return sorted(rows, key=lambda r: r["fault"])


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def col(key: str) -> np.ndarray:
        return np.array([[np.nan if v is None else v for v in r[key]] for r in rows], float)

    return {"faults": len(rows),
            "wall_s_median": float(np.median([r["wall_s"] for r in rows])),
            "model_s_median": float(np.median([r["model_s"] for r in rows])),
            "hf_runs_global_median": float(np.median([r["evaluations"][-1] for r in rows])),
            "hf_runs_local_median": float(np.median([r["local_evaluations"] for r in rows])),
            "e_k_percent_median": np.round(np.nanmedian(col("e_k"), axis=0), 2).tolist(),
            "error_over_crlb_median": np.round(np.median(col("error_over_crlb"), axis=0),
                                               2).tolist(),
            "abs_error_median": np.round(np.median(col("abs_error"), axis=0), 4).tolist(),
            "coverage_k1_k6": float(np.mean(col("covered")[:, :6])),
            "chi2_ratio_median": float(np.median([r["adequacy"]["chi2_ratio"]
                                                  for r in rows]))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", type=int, default=12)
    ap.add_argument("--runs", nargs="+", default=DEFAULT_RUNS, metavar="BUDGET=DIR")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "local_budget_12"
                                         / "summary.json"))
    args = ap.parse_args(argv)
    doc: dict[str, Any] = {"benchmark": "local_budget", "method": METHOD,
                           "command": " ".join([".venv/bin/python", "benchmarks/local_budget.py",
                                                *(argv if argv is not None else sys.argv[1:])]),
                           "names": None, "budgets": {}}
    for item in args.runs:
        budget, _, directory = item.partition("=")
        path = Path(directory) if os.path.isabs(directory) else ROOT / directory
        rows = _runs(path, args.faults)
        if not rows:
            raise SystemExit(f"{path}: no {METHOD} runs among the first {args.faults} faults")
        cfg = json.loads((path / "campaign.json").read_text())
        if int(cfg["local_budget"]) != int(budget):
            raise SystemExit(f"{path} ran with local_budget {cfg['local_budget']}, not {budget}")
        doc["names"] = rows[0]["names"]
        doc["budgets"][budget] = {"dir": directory, **summarise(rows)}
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
