"""Benchmark of the informative compression: dmd-som (paper) vs qdeim vs uniform decimation.

All selectors keep the same number of samples ``n_p`` and are scored on **held-out** scaled-LHS
faults (a second design, ``--test-seed``), never on the training database:

* ``e_rec`` — reconstruction error of the full signal from its ``n_p`` values (gappy POD with
  the training POD basis, spec ``compression.md`` §5.1 (1)):
  ``||Ŷ − Y_te||_F / ||Y_te − ȳ||_F``; ``e_rec_floor`` is the best any point set can do with
  that basis, ``noise_gain`` is ``||(U_r[x̂])⁺||₂`` (amplification of measurement noise).
* ``logdet_fisher`` — identifiability of k (§5.1 (2)): ``F = Jᵀ J / σ²`` with
  ``J = ∂ŷ/∂k`` (``n_p × 7``) by central differences of the HF model at held-out faults
  (one-sided at the box edges), ``σ`` the assumed sensor noise [A]; mean of ``log det F`` over
  the points, and the same for the full signal (``reference_full_signal``).
* ``fit_s`` (median of 3 fits), ``transform_us`` (median per-call time of ``transform``).
* ``build_map_s`` — ``mfdi build-map`` cost: a fresh database of ``--samples`` HF simulations
  on ``--workers`` processes plus the dmd-som fit (target < 60 s on 2 cores).

Run: ``.venv/bin/python benchmarks/compression.py [--samples 100] [--points N] [--workers 2]``;
prints one JSON document on stdout.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mfdi_core.compression import (  # noqa: E402
    DEFAULT_N_POINTS,
    SELECTORS,
    EncodingMap,
    FaultDatabase,
    build_database,
)
from mfdi_core.compression.dmd import energy_rank, thin_svd  # noqa: E402
from mfdi_core.sampling import scaled_lhs  # noqa: E402


def jacobians(K: np.ndarray, h: float, workers: int | None) -> np.ndarray:
    """``∂y/∂k`` (n_pts, n_e, 7) of the HF current by central differences (clipped to [0,1])."""
    from mfdi_core.ema import simulate_batch

    rows, steps = [], []
    for k in K:
        for j in range(7):
            kp, km = k.copy(), k.copy()
            kp[j] = min(1.0, k[j] + h)
            km[j] = max(0.0, k[j] - h)
            rows += [kp, km]
            steps.append(kp[j] - km[j])
    res = simulate_batch(np.array(rows), fidelity="hf", workers=workers)
    cur = np.array([r.current for r in res]).reshape(len(K), 7, 2, -1)
    J = (cur[:, :, 0] - cur[:, :, 1]) / np.array(steps).reshape(len(K), 7, 1)
    return np.transpose(J, (0, 2, 1))


def logdet_fisher(J: np.ndarray, idx: np.ndarray | None, sigma: float) -> float:
    """Mean over points of ``log det(J[idx]ᵀ J[idx] / σ²)`` (−inf if singular)."""
    vals = []
    for Jk in J:
        A = Jk if idx is None else Jk[idx]
        sign, ld = np.linalg.slogdet(A.T @ A / sigma**2)
        vals.append(ld if sign > 0 else -np.inf)
    return float(np.mean(vals))


def transform_time_us(m: EncodingMap, y: np.ndarray, n: int = 2000) -> float:
    best = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            m.transform(y)
        best.append((time.perf_counter() - t0) / n * 1e6)
    return float(np.median(best))


def evaluate(train: FaultDatabase, test: FaultDatabase, J: np.ndarray | None, n_points: int,
             sigma: float, energy: float, selectors=SELECTORS, **dmd_som_options) -> dict:
    """Score every selector at ``n_points`` on the held-out database ``test``."""
    mean = train.Y.mean(axis=1)
    U, s, _ = thin_svd(train.Y - mean[:, None])
    r = min(energy_rank(s, energy, max_rank=train.n_s - 1), n_points)
    Ur = U[:, :r]
    Yt = test.Y - mean[:, None]
    floor = float(np.linalg.norm(Yt - Ur @ (Ur.T @ Yt)) / np.linalg.norm(Yt))
    out = {}
    for sel in selectors:
        opts = dmd_som_options if sel == "dmd-som" else {}
        fits = []
        for _ in range(3):
            t0 = time.perf_counter()
            m = EncodingMap(sel, n_points, energy=energy, **opts).fit(train)
            fits.append(time.perf_counter() - t0)
        idx = m.sample_indices
        vals = m.transform(test.Y.T)
        coef = np.linalg.lstsq(Ur[idx], (vals - mean[idx]).T, rcond=None)[0]
        rec = mean[:, None] + Ur @ coef
        row = {
            "n_points": int(len(idx)), "n_w": m.n_w,
            "e_rec": float(np.linalg.norm(rec - test.Y) / np.linalg.norm(Yt)),
            "e_rec_floor": floor, "decoder_rank": int(r),
            "noise_gain": float(np.linalg.norm(np.linalg.pinv(Ur[idx]), 2)),
            "fit_s": float(np.median(fits)),
            "transform_us": transform_time_us(m, test.Y[:, 0]),
            "map_id": m.map_id,
        }
        if J is not None:
            row["logdet_fisher"] = logdet_fisher(J, idx, sigma)
        for key in ("n_empty_neurons", "n_filled", "som_quantization_error",
                    "som_topographic_error"):
            if key in m.diagnostics:
                row[key] = m.diagnostics[key]
        out[sel] = row
    if J is not None:
        out["reference_full_signal"] = {"n_points": int(train.n_e),
                                        "logdet_fisher": logdet_fisher(J, None, sigma)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--manoeuvre", default="default")
    ap.add_argument("--samples", type=int, default=100, help="training HF simulations")
    ap.add_argument("--seed", type=int, default=0, help="training design seed")
    ap.add_argument("--test-samples", type=int, default=30, help="held-out HF simulations")
    ap.add_argument("--test-seed", type=int, default=1)
    ap.add_argument("--fisher-points", type=int, default=8,
                    help="held-out faults at which the Fisher information is evaluated")
    ap.add_argument("--fd-step", type=float, default=0.02, help="finite-difference step in k")
    ap.add_argument("--sigma", type=float, default=0.1, help="assumed sensor noise [A]")
    ap.add_argument("--points", type=int, default=DEFAULT_N_POINTS)
    ap.add_argument("--energy", type=float, default=None,
                    help="energy threshold (default: the EncodingMap default)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default=None, help="directory to keep the databases in")
    ap.add_argument("--skip-build-timing", action="store_true")
    args = ap.parse_args(argv)

    from mfdi_core.compression.dmd import DEFAULT_ENERGY

    energy = DEFAULT_ENERGY if args.energy is None else args.energy
    report: dict = {"config": vars(args) | {"energy": energy}, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp)
        train_path = cache / f"train-{args.manoeuvre}-{args.samples}-{args.seed}.npz"
        if not args.skip_build_timing:
            t0 = time.perf_counter()
            train = build_database(args.manoeuvre, args.samples, args.seed,
                                   workers=args.workers)
            t_db = time.perf_counter() - t0
            t0 = time.perf_counter()
            EncodingMap(energy=energy, n_points=args.points).fit(train)
            t_fit = time.perf_counter() - t0
            report["build_map"] = {"database_s": t_db, "fit_s": t_fit, "total_s": t_db + t_fit,
                                   "samples": args.samples, "workers": args.workers}
            if not train_path.exists():
                train.save(train_path)
        train = build_database(args.manoeuvre, args.samples, args.seed, workers=args.workers,
                               path=train_path)
        test = build_database(args.manoeuvre, args.test_samples, args.test_seed,
                              workers=args.workers,
                              path=cache / f"test-{args.manoeuvre}-{args.test_samples}-"
                                           f"{args.test_seed}.npz")
        J = None
        if args.fisher_points > 0:
            Kf = scaled_lhs(args.fisher_points, seed=args.test_seed + 1000)
            t0 = time.perf_counter()
            J = jacobians(Kf, args.fd_step, args.workers)
            report["fisher_jacobian_s"] = time.perf_counter() - t0
        report["selectors"] = evaluate(train, test, J, args.points, args.sigma, energy)
    json.dump(report, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
