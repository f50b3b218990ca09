"""The model discrepancy white or correlated along the manoeuvre, from the same global stage.

``mfdi diagnose`` charges its global stage the measured decision time by default, so two runs
of one bag start the local stage from different candidates and a comparison of two noise
treatments mixes in the basin the search found. With fixed costs (``--costs 0.07,0.6``) the
global stage is reproducible and each arm starts from the same candidates: this benchmark
diagnoses every single-manoeuvre seeded bag with the unit's model discrepancy correlated along
the manoeuvre (``ModelDiscrepancy.from_baseline(..., correlated=True)``), white in the fit and
in the estimate's covariance (``white``, ``ModelDiscrepancy.white()``), white in the fit with
the estimate's covariance under the correlation measured on the healthy baseline
(``white_sandwich``, ``from_baseline(..., correlated=False)``: the default) or correlated on I
only (``correlated_current``), and with a
``_zero`` suffix also reported against the unit's zero of the fault laws (its side-car's, as
``mfdi diagnose --params``; the fit is the arm's without it), with a further ``_cal``
suffix with the calibration's uncertainty in the covariance (as ``mfdi diagnose --params``;
the same fit), in process
(``mfdi_core.bags.diagnosis.diagnose_bag`` with the CLI's defaults otherwise), and reports
per run and in medians the metrics of
``bench_seeded.py``. ``--import ARM=DIR`` reads ``mfdi diagnose --json`` outputs named
``<arm>_<nn>.json`` instead (e.g. the same command on another revision).

    python benchmarks/discrepancy_ab.py --bench DIR --unit UNIT.yaml [--arms correlated,white]
        [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_seeded import GROUPS, OUT, diagnosis_metrics  # noqa: E402

COSTS = (0.07, 0.6)


def diagnose(bag: Path, unit_path: str, arm: str) -> dict:
    """One in-process diagnosis of ``bag`` (its result dict, with its wall time)."""
    from mfdi_core.bags.commands import make_diagnoser
    from mfdi_core.bags.diagnosis import diagnose_bag, json_default
    from mfdi_core.fdi.discrepancy import ModelDiscrepancy
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(unit_path)
    cal = arm.endswith("_cal")
    base = arm.removesuffix("_cal")
    base, zero = base.removesuffix("_zero"), base.endswith("_zero")
    if zero and unit.zero_point is None:
        raise SystemExit(f"{unit_path}: its side-car has no zero point (arm {arm})")
    correlated = ModelDiscrepancy.from_baseline(unit.baseline, correlated=True)
    disc = {"correlated": correlated, "white": correlated.white(),
            "white_sandwich": ModelDiscrepancy.from_baseline(unit.baseline, correlated=False),
            "correlated_current": correlated.correlated_only(("current",))}[base]
    t0 = time.perf_counter()
    diag = diagnose_bag(bag, diagnoser_factory=make_diagnoser, costs=COSTS,
                        sensor_noise=unit.sensor_sd, encoding_map=unit.encoding_map,
                        params=unit.params, discrepancy=disc,
                        zero_point=unit.zero_point if zero else None,
                        calibration_uncertainty=unit.calibration_uncertainty if cal else None)
    res = json.loads(json.dumps(diag.to_dict(), default=json_default))["results"][0]
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    return res


def summary(rows: list[dict]) -> dict:
    """Medians of e(k) per group, coverage, sd, χ²/ν (as ``bench_seeded.summarise``)."""
    def med(v: list) -> float | None:
        v = [float(x) for x in v if x is not None]
        return round(float(np.median(v)), 4) if v else None

    s: dict = {f"median_e_{g}": med([r["e_k"][i] for r in rows for i in idx])
               for g, idx in GROUPS.items()}
    s["coverage_k1_k6"] = round(float(np.mean([c for r in rows for c in r["covered"][:6]])), 3)
    s["coverage_per_fault"] = [round(float(np.mean([r["covered"][i] for r in rows])), 3)
                               for i in range(6)]
    s["median_sd_k1_k5"] = med([r["k_std"][i] for r in rows for i in range(5)])
    s["median_sd_per_fault"] = [med([r["k_std"][i] for r in rows]) for i in range(6)]
    s["median_error_over_sd"] = med([r["error_over_sd"][i] for r in rows for i in range(6)])
    s["median_chi2_ratio"] = med([r["chi2_ratio"] for r in rows])
    s["median_chi2_ratio_current"] = med([r["chi2_ratio_channels"]["current"]["chi2_ratio"]
                                          for r in rows if r.get("chi2_ratio_channels")])
    s["n"] = len(rows)
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True)
    ap.add_argument("--unit", required=True)
    ap.add_argument("--arms", default="correlated,white")
    ap.add_argument("--import", dest="imports", action="append", default=[],
                    metavar="ARM=DIR", help="read ARM's results from DIR/<arm>_<nn>.json")
    ap.add_argument("--out", default=str(OUT / "discrepancy_ab.json"))
    args = ap.parse_args()
    bench = Path(args.bench)
    truth = json.loads((bench / "seeded_faults" / "truth.json").read_text())
    bags = sorted(b for b in truth if b.startswith("seeded_") and "fused" not in b)
    out_path = Path(args.out)
    doc = json.loads(out_path.read_text()) if out_path.exists() else {"costs": COSTS,
                                                                       "arms": {}}
    sources = {a: None for a in args.arms.split(",") if a}
    sources.update(dict(x.split("=", 1) for x in args.imports))
    for arm, src in sources.items():
        runs = doc["arms"].setdefault(arm, {"runs": {}})["runs"]
        for bag in bags:
            if bag in runs:
                continue
            if src is None:
                res = diagnose(bench / "seeded_faults" / bag, args.unit, arm)
            else:
                f = Path(src) / f"{arm}_{bag.split('_')[-1]}.json"
                res = json.loads(f.read_text())["results"][0]
            k_true = np.asarray(truth[bag][str(res["manoeuvre_id"])], float)
            runs[bag] = diagnosis_metrics(res, k_true) | {"wall_s": res.get("wall_s")}
            doc["arms"][arm]["summary"] = summary(list(runs.values()))
            out_path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
            print(f"{arm} {bag}: {json.dumps(doc['arms'][arm]['summary'])}", file=sys.stderr,
                  flush=True)
    print(json.dumps({a: v.get("summary") for a, v in doc["arms"].items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
