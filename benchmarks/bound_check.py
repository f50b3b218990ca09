"""Which bound does the estimator's scatter follow: the per-sample noise model's or the measured?

    .venv/bin/python benchmarks/bound_check.py [--faults 3] [--references 24]
        [--out benchmarks/results/bound_check.json]

For each of ``scaled_lhs(--faults, seed=0)`` (incipient faults): the full signal
(I + two phase currents) whitened by a noise profile measured at k* (16 runs), J regressed on
160 design runs at k*, then ``--references`` independent references (each its own switching
realisation plus 0.02 A sensor noise) through the local stage's linearised estimator at k*,
k̂ = k* + F⁻¹ Jᵀ (y − μ̂) with F its J-noise-corrected normal matrix and μ̂ a 2-run mean (no
bounds or trust region, which would truncate the scatter). Prints JSON: per fault and
component the empirical sd of the estimates, the
Cramér–Rao sd under the per-sample noise model (``crlb_for``) and the bound under the measured
noise (``measured_bound``), and their ratios. Resumable: faults already in ``--out`` are kept.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def one_fault(fault: int, k: np.ndarray, refs: int) -> dict:
    from mfdi_core.fdi.campaign import _observations
    from mfdi_core.fdi.design import design_runs, regression_jacobian
    from mfdi_core.fdi.fit_coordinates import model_in_fit_coordinates, to_fault, to_fit
    from mfdi_core.fdi.identifiability import (
        NoiseModel,
        ObservedModel,
        Realisations,
        expected,
        fisher_information,
    )
    from mfdi_core.fdi.noise_profile import NoiseProfile
    from mfdi_core.fdi.references import crlb_for, make_reference, measured_bound

    t0 = time.perf_counter()
    _, obs = _observations({"map_path": None})
    full = obs["full"]
    noise = NoiseModel(sensor_sd=0.02, model_realisations=2)
    model = ObservedModel(full, "hf", workers=2)
    reals = Realisations(700_000_000 + 1_000_000 * fault)
    profile = NoiseProfile.measure(model(np.repeat(k[None], 16, 0), reals.take(16)),
                                   len(full.channels))
    W = profile.whitener(2, 0.02)

    def whitened(K: np.ndarray, r: np.ndarray) -> np.ndarray:
        return profile.apply(W, model(K, r))

    fit_model = model_in_fit_coordinates(whitened)  # eccentricity Cartesian, as the stage
    u = to_fit(k)
    J, g = regression_jacobian(design_runs(fit_model, u, 0.01, 160, reals), u)
    jv = profile.switching_var(W)[:, None] * g[None, :]
    F = fisher_information(J, 1.0, jv)  # the local stage's corrected normal matrix
    est = []
    for i in range(refs):
        ref = make_reference(k, {"full": full}, "independent", 0.02, 5_000 + 100 * fault + i)
        y = profile.apply(W, ref.values["full"])
        r = y - expected(fit_model, u[None], 2, reals)[0]
        est.append(to_fault(u + np.linalg.solve(F, J.T @ r)))
    est = np.array(est)
    emp = np.std(est, axis=0, ddof=1)
    d7 = np.angle(np.exp(2j * np.pi * (est[:, 6] - k[6]))) / (2 * np.pi)  # k7 is a phase
    emp[6] = float(np.sqrt(np.mean(d7 ** 2)))
    white = crlb_for(k, full, noise, workers=2)
    meas = measured_bound(k, full, noise, workers=2)
    return {"fault": fault, "k_true": k.tolist(), "references": refs,
            "empirical_sd": emp.tolist(), "crlb_white_sd": white.tolist(),
            "measured_bound_sd": meas.tolist(),
            "empirical_over_white": (emp / white).tolist(),
            "empirical_over_measured": (emp / meas).tolist(),
            "wall_s": time.perf_counter() - t0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", type=int, default=3)
    ap.add_argument("--references", type=int, default=24)
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "bound_check.json"))
    args = ap.parse_args()
    from mfdi_core.sampling import scaled_lhs

    done = {}
    if os.path.exists(args.out):
        done = {r["fault"]: r for r in json.load(open(args.out)).get("faults", [])}
    K = scaled_lhs(args.faults, seed=0)
    for f in range(args.faults):
        if f not in done:
            done[f] = one_fault(f, K[f], args.references)
            _write(args, done)
    print(json.dumps(_write(args, done), indent=2))
    return 0


def _write(args: argparse.Namespace, done: dict) -> dict:
    rows = [done[f] for f in sorted(done)]
    med = lambda key: np.median([r[key] for r in rows], axis=0).tolist()  # noqa: E731
    out = {"command": " ".join(sys.argv), "faults": rows,
           "median_empirical_over_white": med("empirical_over_white"),
           "median_empirical_over_measured": med("empirical_over_measured")}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    sys.exit(main())
