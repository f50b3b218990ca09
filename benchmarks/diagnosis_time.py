"""Wall time of the default diagnosis (``mfdi diagnose --bag DIR --json``) on the sample bags.

    .venv/bin/python benchmarks/diagnosis_time.py [--bags bags/nominal ...]
        [--out benchmarks/results/diagnosis_time.json]

Runs the CLI as a user would (its defaults: NM-MFEI global stage of budget 60, local stage on
I + phases; the diagnosis node in the running graph: ``benchmarks/node_diagnosis_time.py``)
on each bag, one after the other on this machine, and records per manoeuvre the wall time the
result reports (``elapsed_s``), the time inside the models (``model_cost_s``), the HF runs of
the local stage and the adequacy; prints JSON with the median and worst wall time and the
share of it inside the models. Resumable: bags already in ``--out`` are kept.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
BAGS = ["bags/nominal", "bags/friction_backlash", "bags/short_circuit_b", "bags/eccentricity"]


def diagnose(bag: str) -> list[dict]:
    exe = os.path.join(os.path.dirname(sys.executable), "mfdi")
    out = subprocess.run([exe, "diagnose", "--bag", bag, "--json"], capture_output=True,
                         text=True, cwd=ROOT)
    if out.returncode not in (0, 2):
        raise RuntimeError(f"mfdi diagnose --bag {bag} failed: {out.stderr[-2000:]}")
    rows = []
    for r in json.loads(out.stdout)["results"]:
        rows.append({"bag": bag, "manoeuvre_id": r.get("manoeuvre_id"),
                     "wall_s": r["elapsed_s"], "model_s": r["model_cost_s"],
                     "local_hf_runs": r.get("local_evaluations"), "k": r["k"],
                     "k_std": r.get("k_std"),
                     "adequacy": (r.get("adequacy") or {}).get("chi2_ratio")})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="*", default=BAGS)
    ap.add_argument("--out", default=os.path.join("benchmarks", "results",
                                                  "diagnosis_time.json"))
    args = ap.parse_args()
    done: dict[str, list[dict]] = {}
    if os.path.exists(args.out):
        for r in json.load(open(args.out)).get("manoeuvres", []):
            done.setdefault(r["bag"], []).append(r)
    for bag in args.bags:
        if bag not in done:
            done[bag] = diagnose(bag)
            summary = _write(args, done)
    summary = _write(args, done)
    print(json.dumps(summary, indent=2))
    return 0


def _write(args: argparse.Namespace, done: dict[str, list[dict]]) -> dict:
    rows = [r for bag in done for r in done[bag]]
    wall = np.array([r["wall_s"] for r in rows], float)
    model = np.array([r["model_s"] for r in rows], float)
    out = {"command": " ".join([os.path.relpath(sys.executable, ROOT)] + sys.argv),
           "manoeuvres": rows,
           "wall_s_median": float(np.median(wall)) if len(wall) else None,
           "wall_s_worst": float(np.max(wall)) if len(wall) else None,
           # model_s sums the runs of both workers: CPU-seconds in the models per wall second
           "model_s_per_wall_s_median": float(np.median(model / wall)) if len(wall) else None}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    sys.exit(main())
