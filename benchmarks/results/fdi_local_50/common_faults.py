"""Median e(k), |error|/CRLB and coverage per method on the faults every method finished.

    .venv/bin/python benchmarks/results/fdi_local_50/common_faults.py RUNS.jsonl

Prints one Markdown row per method (e(k1…k6), |err|/CRLB k1…k6, coverage k1–k6, wall s).
"""
from __future__ import annotations

import json
import sys

import numpy as np


def _array(rows: list[dict], key: str) -> np.ndarray:
    return np.array([[np.nan if x is None else x for x in (r[key] or [None] * 7)]
                     for r in rows], float)


def main(path: str) -> None:
    runs = [r for r in map(json.loads, open(path)) if "abs_error" in r]
    by: dict[str, dict[int, dict]] = {}
    for r in runs:
        by.setdefault(r["method"], {})[r["fault"]] = r
    common = sorted(set.intersection(*[set(v) for v in by.values()]))
    print(f"{len(common)} common faults")
    for method, done in by.items():
        rows = [done[f] for f in common]
        e = np.nanmedian(_array(rows, "e_k"), axis=0)[:6]
        q = np.nanmedian(_array(rows, "error_over_crlb"), axis=0)[:6]
        cov = [r["covered"] for r in rows if r.get("covered")]
        c = f"{100 * np.array(cov, float)[:, :6].mean():.0f} %" if cov else "–"
        wall = np.median([r["wall_s"] for r in rows])
        print(f"| {method} | " + " | ".join(f"{x:.1f}" for x in e) + " | "
              + " ".join(f"{x:.1f}" for x in q) + f" | {c} | {wall:.1f} |")


if __name__ == "__main__":
    main(sys.argv[1])
