"""Bench unit, held out: calibrate on half of the healthy manoeuvres, diagnose the other half.

``mfdi calibrate`` then ``mfdi diagnose --params`` on the same bag (the bench workflow) judge
the unit's files on the manoeuvres they were made from; here the calibration (parameters, sensor
noise, healthy baseline, map) sees manoeuvres A and the diagnosis only B, both ways round, so
the adequacy and the upper bounds are those of new manoeuvres of the unit. Each diagnosis is
run with the baseline and without it (``--no-baseline``: the parameters alone), and the held-out
manoeuvres once more fused (``--fuse``: one health state, sd/√M).

    .venv/bin/python benchmarks/bench_holdout.py [--bag DIR] [--out JSON]

Prints the JSON; results are written after every diagnosis and a rerun skips what is there.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPLITS = (((1, 2, 3), (4, 5, 6)), ((4, 5, 6), (1, 2, 3)))


def _entry(r: dict) -> dict:
    a = r.get("adequacy") or {}
    return {"manoeuvre_id": r["manoeuvre_id"], "k": np.round(r["k"], 4).tolist(),
            "k_high": np.round(r["k_high"], 4).tolist(),
            "max_upper_k1_k6": float(np.max(r["k_high"][:6])),
            "chi2_ratio": a.get("chi2_ratio"), "p_value": a.get("p_value"),
            "elapsed_s": r.get("elapsed_s")}


def main() -> int:
    from mfdi_core.bags.calibration import calibrate_unit
    from mfdi_core.bags.diagnosis import diagnose_bag
    from mfdi_core.bags.manoeuvres import bag_manoeuvres
    from mfdi_core.fdi.unit import load_unit

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", default=str(ROOT / "bags" / "bench_unit"))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_unit"
                                         / "holdout.json"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    out = Path(args.out)
    doc = json.loads(out.read_text()) if out.exists() else {"bag": args.bag, "splits": {}}
    found = bag_manoeuvres(args.bag)
    by_id = {m.manoeuvre_id: m for m in found.complete}
    tmp = Path(tempfile.mkdtemp(prefix="mfdi-holdout-"))
    for cal_ids, test_ids in SPLITS:
        name = f"calibrate {','.join(map(str, cal_ids))} / diagnose {','.join(map(str, test_ids))}"
        split = doc["splits"].setdefault(name, {"diagnoses": {}})
        if len(split["diagnoses"]) == 2 * len(test_ids) + 1:
            continue
        unit_yaml = tmp / f"unit_{'_'.join(map(str, cal_ids))}.yaml"
        t0 = time.perf_counter()
        cal, _ = calibrate_unit([by_id[i] for i in cal_ids], unit_yaml, workers=args.workers,
                                sources=[args.bag])
        split["calibration"] = {"names": list(cal.names), "chi2_ratio": cal.chi2_ratio,
                                "theta": np.round(cal.theta, 5).tolist(),
                                "baseline": cal.baseline.summary(),
                                "wall_s": time.perf_counter() - t0}
        unit = load_unit(unit_yaml)
        runs = [(f"{i} {label}", [i], base, False) for label, base in
                (("baseline", unit.baseline), ("parameters only", None)) for i in test_ids]
        runs.append(("fused baseline", list(test_ids), unit.baseline, True))
        for key, ids, base, fuse in runs:
            if key in split["diagnoses"]:
                continue
            diag = diagnose_bag(args.bag, encoding_map=unit.encoding_map, params=unit.params,
                                sensor_noise=unit.sensor_sd, manoeuvre_ids=ids, baseline=base,
                                fuse=fuse)
            split["diagnoses"][key] = _entry(diag.results[0])
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(doc, indent=1) + "\n")
            print(name, key, json.dumps(split["diagnoses"][key]), file=sys.stderr, flush=True)
    if "eccentricity_bound" not in doc:
        doc["eccentricity_bound"] = _eccentricity_bound(args.workers)
        out.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc, indent=1))
    return 0


def _eccentricity_bound(workers: int) -> dict:
    """The measured bound (:func:`mfdi_core.fdi.references.measured_bound`) of one manoeuvre at
    a small eccentricity (k6 = 0.03) in two directions, with the committed bench unit's
    parameters and noise (its baseline's share included) and with the simulated references'
    sensor noise (0.02 A, no baseline): what a single manoeuvre can say about k6."""
    from mfdi_core.compression.channels import FullSignal
    from mfdi_core.fdi.identifiability import NoiseModel
    from mfdi_core.fdi.references import measured_bound
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(ROOT / "config" / "units" / "bench_unit.yaml")
    share = unit.baseline.share if unit.baseline is not None else 0.0
    noises = {"bench unit": NoiseModel(sensor_sd=unit.sensor_sd, model_realisations=2,
                                       baseline_share=share),
              "simulated reference": NoiseModel(sensor_sd=0.02, model_realisations=2)}
    out: dict = {"k6": 0.03, "baseline_share": share, "sd": {}}
    for phase in (0.0, 0.25):
        k = np.array([0, 0, 0, 0, 0, 0.03, phase])
        for label, noise in noises.items():
            sd = measured_bound(k, FullSignal.of("default"), noise, params=unit.params,
                                workers=workers)
            out["sd"][f"k7 = {phase} ({label})"] = np.round(sd, 4).tolist()
            print("bound", phase, label, np.round(sd, 4).tolist(), file=sys.stderr, flush=True)
    return out


if __name__ == "__main__":
    sys.exit(main())
