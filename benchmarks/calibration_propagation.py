"""What the unit calibration's own uncertainty adds to a bench diagnosis's intervals.

A diagnosis takes the unit's calibrated parameters θ̂ as exact. They are estimates (their
covariance Cov_θ is in the unit's calibration side-car: relative sd and correlation), and the
faults' estimate moves with them to first order (the implicit-function theorem on the normal
equations of the whitened fit; the "propagation of nuisance-parameter uncertainty" of
Gauss–Markov estimation, e.g. Seber & Wild, *Nonlinear Regression*, 1989, §2.1):

    k̂(θ) ≈ k̂(θ̂) + G (θ − θ̂),     G = −(J_kᵀ W J_k)⁻¹ J_kᵀ W J_θ,
    Cov_k += G Cov_θ Gᵀ,

J_k = ∂μ/∂k and J_θ = ∂μ/∂θ at the diagnosis's k̂ (central differences of HF run means, θ the
relative deviations p = p⁰ (1 + θ) of the calibration), W = Σ⁻¹ the diagnosis's residual
covariance (the per-sample switching noise measured at k̂, the sensor noise and the unit's
model discrepancy correlated along the manoeuvre: ``mfdi_core.fdi.fit_covariance.
residual_whitener``). The noise of the measured J_θ adds B diag(s²) Bᵀ per column on average
(B = (J_kᵀWJ_k)⁻¹J_kᵀW^{1/2}, s² the whitened switching variance of a difference); it is taken
out (floored at 0). Two sets of θ: the calibrated parameters with their Cov_θ, and
(``--uncalibrated``) the candidates left at their design value, each with its relative
Cramér–Rao sd from the calibration's selection (independent).

The propagation is the diagnosis's own (``mfdi_core.fdi.calibration_uncertainty``, which ``mfdi
diagnose --params`` applies since); this script applies it after the fact to a results file of
diagnoses made without it, with the two sets apart.

Per single-manoeuvre diagnosis of a ``bench_seeded.py`` results file: the sd added to k1–k6,
and the coverage of the 95 % intervals k̂ ± 1.96 √(sd² + added) (a lower bound the diagnosis
set to 0 stays 0). JSON beside the results (``<label>_propagation.json``).

    python benchmarks/calibration_propagation.py --bench DIR --unit UNIT.yaml \
        --results benchmarks/results/bench_seeded/correlated.json [--uncalibrated]

With ``--projection`` it measures instead G δ̂ at each estimate: how far the unit's healthy
baseline δ̂ (a fixed, not a random, discrepancy) moves k̂, against the diagnosis's error.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

PHASE = 6
Z95 = 1.959963984540054


def _theta_sets(side: dict, params, uncalibrated: bool) -> list[tuple[str, object]]:
    """(label, CalibrationUncertainty) of the calibrated parameters and, optionally, of the
    candidates left at the design value (``mfdi_core.fdi.calibration_uncertainty``, split)."""
    from mfdi_core.fdi.calibration_uncertainty import CalibrationUncertainty

    cu = CalibrationUncertainty.from_side_car(side, params)
    n = cu.calibrated
    parts = [("calibrated", slice(0, n))] + ([("uncalibrated", slice(n, None))]
                                             if uncalibrated else [])
    return [(label, CalibrationUncertainty(cu.names[sl], cu.nominal[sl],
                                           cu.covariance[sl, sl], n if sl.start == 0 else 0))
            for label, sl in parts]


def _model_at(obs, workers: int, params):
    from mfdi_core.ema.observed import ObservedModel

    return ObservedModel(obs, "hf", params, workers=workers)


def propagate_one(bag: Path, k: np.ndarray, params, noise, side: dict, args) -> dict:
    """G Cov_θ Gᵀ of one diagnosis (module doc)."""
    from mfdi_core.bags.commands import bag_manoeuvres
    from mfdi_core.compression.channels import FullSignal
    from mfdi_core.ema.observed import ObservedModel, Realisations, central_jacobian
    from mfdi_core.fdi.calibration_uncertainty import CalibrationShare, propagated_covariance
    from mfdi_core.fdi.fit_covariance import residual_whitener
    from mfdi_core.fdi.noise_profile import NoiseProfile

    man = bag_manoeuvres(bag).complete[0]
    obs = FullSignal.of("default")
    model = ObservedModel(obs, "hf", params, workers=args.workers)
    first = 900_000
    P = np.asarray(model(np.repeat(k[None], 8, axis=0), np.arange(first, first + 8)), float)
    profile = NoiseProfile.measure(P, len(obs.channels), 50)
    W = residual_whitener(profile, noise, 2)
    Jk = central_jacobian(model, k, args.k_step, args.runs, Realisations(first + 10_000))
    Jkw = W.apply(Jk.T).T
    F = Jkw.T @ Jkw
    Fi = np.linalg.pinv(F)
    B = Fi @ Jkw.T
    sw = W.switching_var()
    out = {"manoeuvre": man.manoeuvre_id}
    runs = 8 + 2 * 7 * args.runs
    if args.projection:   # G δ̂: what the healthy baseline moves k̂ by at this estimate
        base = side["baseline"]["discrepancy"]
        delta = np.concatenate([np.asarray(base[c], float) for c in obs.channels])
        shift = W.project(B) @ delta
        out["baseline_projection"] = shift.round(5).tolist()
        out["hf_runs"] = runs
        return out
    for label, cu in _theta_sets(side, params, args.uncalibrated):
        share = CalibrationShare(cu, params, partial(_model_at, obs, args.workers),
                                 runs=args.runs, step=args.theta_step)
        reals = np.arange(first + 100_000, first + 100_000 + args.runs)  # common to all sides
        Jtw = share.sensitivity(k, reals, W.apply)
        runs += share.hf_runs
        ones = np.ones(Jkw.shape[0])
        raw = propagated_covariance(Jkw, ones, None, Jtw, cu.covariance, None, args.runs,
                                    args.theta_step)
        added = propagated_covariance(Jkw, ones, None, Jtw, cu.covariance, sw, args.runs,
                                      args.theta_step)
        out[label] = {"names": list(cu.names),
                      "added_sd": np.sqrt(np.diag(added)).round(5).tolist(),
                      "added_sd_raw": np.sqrt(np.maximum(np.diag(raw), 0)).round(5).tolist()}
    out["hf_runs"] = runs
    return out


def coverage(entry: dict, added: np.ndarray) -> tuple[list[bool], list[float]]:
    """Coverage of k1–k6 by k̂ ± 1.96 √(sd² + added²), clipped to [0, 1], the lower bound 0
    where the diagnosis reported 0 (its absent-fault check; known when the results file has
    ``k_low``)."""
    k, kt = np.asarray(entry["k"], float), np.asarray(entry["k_true"], float)
    sd = np.sqrt(np.asarray(entry["k_std"], float) ** 2 + np.asarray(added, float) ** 2)
    zero = np.asarray(entry["k_low"], float) <= 0 if entry.get("k_low") else np.zeros(7, bool)
    lo = np.where(zero, 0.0, np.clip(k - Z95 * sd, 0.0, 1.0))
    hi = np.clip(k + Z95 * sd, 0.0, 1.0)
    cov = [(bool(lo[i] - 1e-12 <= kt[i] <= hi[i] + 1e-12)) for i in range(6)]
    return cov, sd[:6].round(5).tolist()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True)
    ap.add_argument("--unit", required=True)
    ap.add_argument("--results", required=True, help="a bench_seeded.py results JSON")
    ap.add_argument("--runs", type=int, default=6, help="HF runs per side of a difference")
    ap.add_argument("--k-step", type=float, default=0.05)
    ap.add_argument("--theta-step", type=float, default=0.03, help="relative step of θ")
    ap.add_argument("--uncalibrated", action="store_true")
    ap.add_argument("--projection", action="store_true",
                    help="only G δ̂: the shift of k̂ the healthy baseline δ̂ would cause at each "
                    "estimate (<label>_projection.json)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from mfdi_core.ema.noise_model import NoiseModel
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(args.unit)
    side = json.loads(Path(args.unit).with_name(Path(args.unit).stem + ".calibration.json")
                      .read_text())
    noise = unit.discrepancy.noise(NoiseModel(sensor_sd=float(unit.sensor_sd)),
                                   ["current", "phase_a", "phase_b"])
    res_path = Path(args.results)
    doc = json.loads(res_path.read_text())
    out_path = res_path.with_name(res_path.stem + ("_projection.json" if args.projection
                                                   else "_propagation.json"))
    out = json.loads(out_path.read_text()) if out_path.exists() else {"runs": {}}
    out["settings"] = {"runs": args.runs, "k_step": args.k_step,
                       "theta_step": args.theta_step, "unit": args.unit,
                       "results": res_path.name}
    for key, entry in doc["diagnoses"].items():
        if key.endswith(":fused") or "k_std" not in entry or key in out["runs"]:
            continue
        bag = Path(args.bench) / "seeded_faults" / key.split(":")[0]
        if not re.fullmatch(r"seeded_\d+", bag.name):
            continue   # one-manoeuvre bags only
        t0 = time.perf_counter()
        row = propagate_one(bag, np.asarray(entry["k"], float), unit.params, noise, side, args)
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        row["error"] = (np.asarray(entry["k"], float) - np.asarray(entry["k_true"], float)
                        ).round(5).tolist()
        for label in ("calibrated", "uncalibrated"):
            if label in row:
                row[label]["covered"], row[label]["sd"] = coverage(
                    entry, np.array(row[label]["added_sd"]))
        if "uncalibrated" in row:
            both = np.hypot(row["calibrated"]["added_sd"], row["uncalibrated"]["added_sd"])
            row["both"] = dict(zip(("covered", "sd"), coverage(entry, both),
                                   strict=True))
        if not args.projection:
            row["diagnosis"] = dict(zip(("covered", "sd"), coverage(entry, np.zeros(7)),
                                        strict=True))
            row["diagnosis"]["reported_covered"] = entry["covered"][:6]
        out["runs"][key] = row
        out["summary"] = {} if args.projection else summary(out["runs"])
        out_path.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
        print(f"{key}: {json.dumps(out['summary'])}", file=sys.stderr, flush=True)
    print(json.dumps(out.get("summary"), indent=1))
    return 0


def summary(runs: dict) -> dict:
    """Coverage over k1–k6 and median sd of k1–k5: the diagnosis's and with each addition."""
    s = {}
    rows = [r["diagnosis"] for r in runs.values()]
    if rows:
        s["coverage_reported"] = float(np.mean([c for r in rows for c in r["reported_covered"]]))
    for label in ("diagnosis", "calibrated", "uncalibrated", "both"):
        rows = [r[label] for r in runs.values() if label in r]
        if rows:
            s[f"coverage_{label}"] = float(np.mean([c for r in rows for c in r["covered"]]))
            s[f"median_sd_k1_k5_{label}"] = float(np.median([x for r in rows
                                                             for x in r["sd"][:5]]))
    s["n"] = len(runs)
    return s


if __name__ == "__main__":
    raise SystemExit(main())
