"""Wrong-basin rate of the local stage with and without the phase currents.

    .venv/bin/python benchmarks/fdi.py --faults 12 --workers 2 --methods ego+local \\
        --out benchmarks/results/fdi_local_full
    .venv/bin/python benchmarks/fdi.py --faults 12 --workers 2 --methods ego+local \\
        --local-observation current --out benchmarks/results/fdi_local_current
    .venv/bin/python benchmarks/wrong_basin.py          # prints JSON

Per campaign directory: the faults whose largest short circuit (true > 0.05) is estimated in
another phase, the fits left above the noise level (χ²/ν > 1.1 against the measured noise), the
median of the largest short-circuit |error|, median e(k_i) and the 95 % coverage of k1–k6.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mfdi_core.fdi.campaign import load_runs  # noqa: E402

RESULTS = os.path.join("benchmarks", "results")


def basin_stats(directory: str) -> dict:
    """The wrong-basin figures of one campaign directory (module doc)."""
    runs = load_runs(directory)
    wrong, rejected, sc_err = [], [], []
    for r in runs:
        kt, ke = np.array(r["k_true"]), np.array(r["k_est"])
        if kt[2:5].max() > 0.05:
            wrong.append(bool(np.argmax(kt[2:5]) != np.argmax(ke[2:5])))
        rejected.append(bool(r["adequacy"]["chi2_ratio"] > 1.1))
        sc_err.append(float(np.abs(kt[2:5] - ke[2:5]).max()))
    cov = np.array([[np.nan if c is None else float(c) for c in r["covered"]] for r in runs])
    e = np.array([[np.nan if x is None else float(x) for x in r["e_k"]] for r in runs])
    return {"faults": len(runs), "wrong_phase": int(sum(wrong)), "with_sc_fault": len(wrong),
            "above_noise_level": int(sum(rejected)),
            "sc_abs_error_max_median": float(np.median(sc_err)),
            "e_k_median": np.nanmedian(e, axis=0).round(2).tolist(),
            "coverage_k1_k6": float(np.nanmean(cov[:, :6]))}


def main() -> int:
    out = {name: basin_stats(os.path.join(RESULTS, name))
           for name in ("fdi_local_full", "fdi_local_current")
           if os.path.exists(os.path.join(RESULTS, name, "runs.jsonl"))}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
