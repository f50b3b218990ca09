"""Re-measure finished campaign runs against the current bound, without re-running them.

    .venv/bin/python benchmarks/rebound.py --from benchmarks/results/fdi_local_50 \\
        --methods ego,mfei,nm-mfei,least-squares --out benchmarks/results/fdi_local_50b

For methods whose code did not change since the source campaign (the global stage alone and
the least-squares peer), the estimates, intervals and timings stay what they were; only the
yardstick is new: the bound under the measured noise (``references.measured_bound``) and the
per-sample CRLB beside it, for the signal each method used (the map with one HF run for the
global methods, the full signal for the peer). Each record gets ``rebound_from`` (source
directory). Appends to ``--out``/runs.jsonl (bounds cached in its crlb.jsonl); records already
there are skipped, so the script resumes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def rebound(rec: dict, out_dir: str, src: str) -> dict:
    from mfdi_core.fdi.campaign import _crlb, _observations, error_metrics, parse_method
    from mfdi_core.fdi.identifiability import NoiseModel

    _, obs = _observations({"map_path": None})
    signal = rec.get("signal") or ("full" if parse_method(rec["method"])[0] == "least-squares"
                                   else "map")
    noise = NoiseModel(sensor_sd=0.02, model_realisations=1, reference_switching=True)
    item = {"fault": rec["fault"], "k_true": rec["k_true"],
            "runs_path": os.path.join(out_dir, "runs.jsonl")}
    k_true = np.asarray(rec["k_true"], float)
    k_est = None if rec.get("k_est") is None else np.asarray(rec["k_est"], float)
    k_std = None if rec.get("k_std") is None else np.asarray(
        [np.nan if v is None else v for v in rec["k_std"]], float)
    bound = np.asarray(_crlb(item, signal, obs[signal], noise), float)
    white = np.asarray(_crlb(item, signal, obs[signal], noise, measured=False), float)
    new = dict(rec)
    new.update(error_metrics(k_true, k_est, k_std, bound))
    if rec.get("covered") is not None:  # the interval the run reported stays its own
        new["covered"] = rec["covered"]
    if k_est is not None:
        new["crlb_white_sd"] = white.tolist()
        new["error_over_crlb_white"] = (np.asarray(new["abs_error"]) / white).tolist()
    new["signal"] = signal
    new["rebound_from"] = src
    return new


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="src", required=True)
    ap.add_argument("--methods", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    methods = args.methods.split(",")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "runs.jsonl")
    done = set()
    if os.path.exists(path):
        for line in open(path):
            r = json.loads(line)
            done.add((r["fault"], r["method"]))
    for line in open(os.path.join(args.src, "runs.jsonl")):
        rec = json.loads(line)
        if rec["method"] in methods and (rec["fault"], rec["method"]) not in done:
            new = rebound(rec, args.out, args.src)
            with open(path, "a") as fh:
                fh.write(json.dumps(new) + "\n")
            print(f"{rec['method']} fault {rec['fault']}: |err|/bound "
                  f"{np.round(new['error_over_crlb'][:6], 1).tolist()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
