"""χ² of the diagnosis's own likelihood at the implanted k* and at the answers of several runs.

Two diagnoses of one seeded bag with measured costs can land on different short-circuit splits
with intervals that exclude each other. This benchmark asks the likelihood itself: for one bag
it evaluates χ² (in all and per channel) of ``mfdi diagnose --params UNIT`` 's local stage — I
and the phases, the unit's correlated model discrepancy, the noise profile measured at the
first answer — at the truth and at the answer of each given ``bench_seeded.py`` result file,
each from ``--reps`` independent sets of ``--runs`` replicate HF runs (the χ²'s own scatter).
The answers and the truth are the unit's k (after its zero point); they are moved back to the
model's k before the runs, as the diagnosis fitted them (``truth_at_the_models_zero``: the
truth read as the model's k, the unit's zero ignored).

    python benchmarks/basin_chi2.py --bench DIR --unit UNIT.yaml --bag seeded_00 \\
        --results benchmarks/results/bench_seeded/zero.json,.../zero2.json [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "bench_seeded" / "basin_chi2.json"


def model_k(k_unit: np.ndarray, zero: object) -> np.ndarray:
    """The model's k of a unit k (``FaultZeroPoint.model_k``; itself without a zero point)."""
    return np.clip(np.asarray(k_unit, float), 0, 1) if zero is None else zero.model_k(k_unit)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True)
    ap.add_argument("--unit", required=True)
    ap.add_argument("--bag", required=True)
    ap.add_argument("--results", required=True, help="comma-separated bench_seeded JSONs")
    ap.add_argument("--runs", type=int, default=24)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    from mfdi_core.bags.intake import observe
    from mfdi_core.bags.manoeuvres import bag_manoeuvres
    from mfdi_core.fdi import in_process_local_stage, local_observation
    from mfdi_core.fdi.identifiability import Realisations
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(args.unit)
    bench = Path(args.bench) / "seeded_faults"
    man = bag_manoeuvres(bench / args.bag).complete[0]
    truth = json.loads((bench / "truth.json").read_text())[args.bag][str(man.manoeuvre_id)]
    answers = {"truth": model_k(np.asarray(truth, float), unit.zero_point),
               "truth_at_the_models_zero": model_k(np.asarray(truth, float), None)}
    for f in args.results.split(","):
        res = json.loads(Path(f).read_text())["diagnoses"][f"{args.bag}:{man.manoeuvre_id}"]
        answers[Path(f).stem] = model_k(np.asarray(res["k"], float), unit.zero_point)
    obs = local_observation("full", unit.encoding_map)
    stage = in_process_local_stage(obs, params=unit.params, sensor_sd=unit.sensor_sd,
                                   discrepancy=unit.discrepancy)
    y = observe(obs, man)
    first = next(v for name, v in answers.items() if not name.startswith("truth"))
    fine, _ = stage._profile_residual(y, first, Realisations(5_000))
    out: dict = {"bag": args.bag, "unit": args.unit, "runs": args.runs, "answers": {}}
    for name, k in answers.items():
        rows = []
        for rep in range(args.reps):
            runs = stage._runs_at(k, Realisations(9_000 + 100 * rep), args.runs)
            a = stage.adequacy_at(y, k, Realisations(0), fine.profile, runs)
            n = len(y) // len(obs.channels)
            rows.append({"chi2": round(float(a["chi2"]), 1),
                         **{c: round(float(np.sum(a["value_chi2"][i * n:(i + 1) * n])), 1)
                            for i, c in enumerate(obs.channels)}})
        out["answers"][name] = {"k_model": np.round(k, 4).tolist(), "chi2": rows}
        print(name, rows, file=sys.stderr, flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
