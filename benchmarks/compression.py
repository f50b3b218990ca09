"""Benchmarks of the informative compression: identifiability (CRLB) and reconstruction.

``--mode crlb`` (default) — how much of the full signal's information a map
keeps. For every selector (``dmd-som`` (paper), ``qdeim``, ``uniform``, ``fisher``), every
total number of points N (``--points``, default 40,120,240,480) and two channel sets (I only,
the paper's mode; I + phase A + phase B, docs/identifiability.md §7) it reports the
Cramér–Rao bound of each fault component on the map's values divided by

* the CRLB of the full 2 kHz signal of the same channels (``ratio_same``), and
* the CRLB of the full I + phase A + phase B signal (``ratio_iab``),

per held-out fault and as the median over held-out faults (``--test-faults`` scaled-LHS faults,
seed ``--test-seed``, never the training faults). The bound is ``sqrt(diag (JᵀΣ⁻¹J)⁻¹)`` with
J the Jacobian of the realisation-averaged HF signal (``mfdi_core.fdi.identifiability``;
central differences, ``--step``, ``--test-realisations`` runs per side) and Σ the default
noise model (switching noise of reference and one-run model, 0.02 A sensor noise). The
Jacobian of a map's values is the Jacobian of the full signal at the map's samples, so one
full-signal J per held-out fault scores every map. Training data: ``fisher`` — Jacobians at
``--train-faults`` scaled-LHS faults (seed ``--seed``, ``--train-realisations`` per side);
the other selectors — the ``--samples`` HF snapshot database of each channel (seed ``--seed``,
as ``mfdi build-map``), N split evenly over the channels; Q-DEIM needs more snapshots than
points per channel, so large N are ``n/a`` for it.

Because greedy D-optimal picks are nested, one fisher fit of ``--scan-max`` points gives the
fisher map of every smaller N; ``fisher_scan`` lists the median ratios against N and
``smallest_n`` the first N at which the fisher map's CRLB ≤ ``--target`` × the full-signal CRLB
of the same channels for friction and the three short circuits (median over held-out faults).

Caveat: J is estimated from a few realisations, and its noise adds spurious information
(≈ n σ_J²/σ² on the diagonal of F over n values). Measured: with ``--test-realisations 6``
instead of 3 the full-signal bounds grow by 5–25 % (friction 0.00145 → 0.00154 for I), while
the ratios move by about ±10 % and the fisher smallest N from 380 to 400 (I) and 990 to 1090
(I+A+B): the absolute bounds are optimistic, the ratios are stable to that level.

Resumable: Jacobians and databases are cached in ``--cache`` (default
``runs/benchmark_compression``), the JSON (``--out``, default
``benchmarks/results/compression_crlb.json``) is rewritten after every entry and entries already
there (same configuration) are skipped.

``--mode reconstruction`` — dmd-som (paper) vs qdeim vs uniform decimation.
All selectors keep the same number of samples ``n_p`` and are scored on **held-out** scaled-LHS
faults (a second design, ``--test-seed``), never on the training database:

* ``e_rec`` — reconstruction error of the full signal from its ``n_p`` values (gappy POD with
  the training POD basis, docs/compression.md §5.1 item 1):
  ``||Ŷ − Y_te||_F / ||Y_te − ȳ||_F``; ``e_rec_floor`` is the best any point set can do with
  that basis, ``noise_gain`` is ``||(U_r[x̂])⁺||₂`` (amplification of measurement noise).
* ``logdet_fisher`` — identifiability of k (§5.1 (2)): ``F = Jᵀ J / σ²`` with
  ``J = ∂ŷ/∂k`` (``n_p × 7``) by central differences of the HF model at held-out faults
  (one-sided at the box edges), ``σ`` the assumed sensor noise [A]; mean of ``log det F`` over
  the points, and the same for the full signal (``reference_full_signal``).
* ``fit_s`` (median of 3 fits), ``transform_us`` (median per-call time of ``transform``).
* ``build_map_s`` — ``mfdi build-map`` cost: a fresh database of ``--samples`` HF simulations
  on ``--workers`` processes plus the dmd-som fit (target < 60 s on 2 cores).

Run: ``.venv/bin/python benchmarks/compression.py --mode reconstruction [--samples 100]
[--points N] [--workers 2]``; prints one JSON document on stdout.

Run (CRLB): ``.venv/bin/python benchmarks/compression.py [--workers 2]``.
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


def reconstruction_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="compression benchmark: reconstruction")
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



# -- CRLB mode --------------------------------------------------------------------------------
CRLB_SELECTORS = ("dmd-som", "qdeim", "uniform", "fisher")
CHANNEL_SETS = {"I": ("current",), "I+A+B": ("current", "phase_a", "phase_b")}
#: Components the target is about: friction and the three short circuits.
TARGET_COMPONENTS = (0, 2, 3, 4)


def _json_float(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _crlb(J: np.ndarray, sd: np.ndarray) -> np.ndarray:
    from mfdi_core.fdi.identifiability import crlb_sd, fisher_information

    return crlb_sd(fisher_information(J, sd))


def _nanmedian(a: np.ndarray) -> list[float | None]:
    """Median over faults (axis 0) per component, ignoring faults where the ratio is undefined."""
    out = []
    for col in np.asarray(a, float).T:
        col = col[np.isfinite(col)]
        out.append(float(np.median(col)) if len(col) else None)
    return out


class Scorer:
    """CRLB of any value set of the full I+A+B signal at the held-out faults."""

    def __init__(self, test, noise) -> None:
        from mfdi_core.compression.channels import channel_kind

        self.test = test                      # JacobianSet of the held-out faults, I+A+B
        kinds = [channel_kind(c) for c in test.channels for _ in range(test.n_samples)]
        self.sd = noise.value_sd(kinds)
        n_e = test.n_samples
        self.full = {}
        for name, chans in CHANNEL_SETS.items():
            rows = np.concatenate([np.arange(test.channels.index(c) * n_e,
                                             (test.channels.index(c) + 1) * n_e) for c in chans])
            self.full[name] = self.crlb(rows)

    def crlb(self, rows: np.ndarray) -> np.ndarray:
        """(n_test_faults, 7) CRLB sd of the values ``rows`` (indices into the I+A+B vector)."""
        return np.array([_crlb(Jf[rows], self.sd[rows]) for Jf in self.test.J])

    def ratios(self, rows: np.ndarray, channel_set: str) -> dict:
        c = self.crlb(rows)
        with np.errstate(invalid="ignore", divide="ignore"):
            same = c / self.full[channel_set]
            iab = c / self.full["I+A+B"]
        return {"crlb": c, "ratio_same": same, "ratio_iab": iab,
                "median_ratio_same": _nanmedian(same), "median_ratio_iab": _nanmedian(iab)}


def _meets(median: list[float | None], target: float) -> bool:
    return all(median[j] is not None and median[j] <= target for j in TARGET_COMPONENTS)


def _write(path: Path, report: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def crlb_main(argv: list[str] | None = None) -> int:
    from mfdi_core.compression import ChannelMap, build_channel_databases, build_jacobians
    from mfdi_core.compression.channels import DEFAULT_CHANNELS
    from mfdi_core.ema.faults import FAULT_NAMES
    from mfdi_core.fdi.identifiability import NoiseModel

    ap = argparse.ArgumentParser(description="compression benchmark: CRLB ratio per selector")
    ap.add_argument("--mode", default="crlb")
    ap.add_argument("--manoeuvre", default="default")
    ap.add_argument("--points", default="40,120,240,480", help="total points N (comma list)")
    ap.add_argument("--samples", type=int, default=100, help="HF snapshots per channel database")
    ap.add_argument("--seed", type=int, default=0, help="training design seed")
    ap.add_argument("--train-faults", type=int, default=16, help="fisher training faults")
    ap.add_argument("--train-realisations", type=int, default=2)
    ap.add_argument("--test-faults", type=int, default=6, help="held-out faults (>= 5)")
    ap.add_argument("--test-seed", type=int, default=1)
    ap.add_argument("--test-realisations", type=int, default=3)
    ap.add_argument("--step", type=float, default=0.03)
    ap.add_argument("--sensor-noise", type=float, default=0.02)
    ap.add_argument("--model-realisations", type=int, default=1)
    ap.add_argument("--target", type=float, default=1.5)
    ap.add_argument("--scan-max", type=int, default=1200, help="largest fisher N scanned")
    ap.add_argument("--scan-step", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default="runs/benchmark_compression")
    ap.add_argument("--out", default="benchmarks/results/compression_crlb.json")
    args = ap.parse_args(argv)
    if args.test_seed == args.seed:
        raise SystemExit("--test-seed must differ from --seed (held-out faults)")
    points = [int(v) for v in args.points.split(",")]
    cache, out = Path(args.cache), Path(args.out)
    config = {k: v for k, v in vars(args).items() if k not in ("workers", "cache", "out")}
    report: dict = {}
    if out.exists():
        old = json.loads(out.read_text(encoding="utf-8"))
        if old.get("config") == config:
            report = old
    if not report:
        report = {"benchmark": "compression_crlb", "config": config, "cpus": os.cpu_count(),
                  "fault_names": list(FAULT_NAMES), "timing_s": {}, "entries": {}}
    timing = report["timing_s"]
    t_all = time.perf_counter()

    def stage(name, fn):
        t0 = time.perf_counter()
        val = fn()
        timing.setdefault(name, time.perf_counter() - t0)
        return val

    tag = f"{args.manoeuvre}-s{args.step}"
    train = stage("train_jacobians", lambda: build_jacobians(
        args.manoeuvre, args.train_faults, args.seed, DEFAULT_CHANNELS, step=args.step,
        realisations=args.train_realisations, workers=args.workers,
        path=cache / f"train-J-{tag}-{args.train_faults}-{args.seed}-"
                     f"r{args.train_realisations}.npz"))
    test = stage("test_jacobians", lambda: build_jacobians(
        args.manoeuvre, args.test_faults, args.test_seed, DEFAULT_CHANNELS, step=args.step,
        realisations=args.test_realisations, workers=args.workers,
        path=cache / f"test-J-{tag}-{args.test_faults}-{args.test_seed}-"
                     f"r{args.test_realisations}.npz"))
    dbs = stage("channel_databases", lambda: build_channel_databases(
        args.manoeuvre, args.samples, args.seed, DEFAULT_CHANNELS, workers=args.workers,
        path=cache / f"db-{args.manoeuvre}-{args.samples}-{args.seed}.npz"))
    dist = np.min(np.linalg.norm(test.K[:, None] - np.concatenate([train.K, dbs["current"].K])
                                 [None], axis=-1))
    noise = NoiseModel(sensor_sd=args.sensor_noise, model_realisations=args.model_realisations)
    scorer = Scorer(test, noise)
    report["held_out"] = {"K": test.K.tolist(), "min_distance_to_training": float(dist)}
    report["noise"] = noise.to_dict()
    report["full_signal_crlb"] = {
        name: {"per_fault": [[_json_float(v) for v in row] for row in c],
               "median": _nanmedian(c)} for name, c in scorer.full.items()}
    _write(out, report)

    entries = report["entries"]
    for cs_name, chans in CHANNEL_SETS.items():
        for sel in CRLB_SELECTORS:
            for n in points:
                key = f"{cs_name}/{sel}/{n}"
                if key in entries:
                    continue
                t0 = time.perf_counter()
                row: dict = {"channels": list(chans), "selector": sel, "n_points": n}
                try:
                    if sel == "fisher":
                        m = ChannelMap("fisher", n, channels=chans, noise=noise).fit(
                            train.select(chans))
                    else:
                        m = ChannelMap(sel, n, channels=chans).fit(dbs)
                except ValueError as exc:
                    row["error"] = str(exc)
                    entries[key] = row
                    _write(out, report)
                    print(f"{key:24s} n/a: {exc}", file=sys.stderr)
                    continue
                r = scorer.ratios(m.rows_in(test.channels), cs_name)
                row.update({
                    "map_id": m.map_id,
                    "points_per_channel": {c: int(len(v)) for c, v in m.sample_indices.items()},
                    "median_ratio_same": r["median_ratio_same"],
                    "median_ratio_iab": r["median_ratio_iab"],
                    "ratio_same_per_fault": [[_json_float(v) for v in x]
                                             for x in r["ratio_same"]],
                    "meets_target": _meets(r["median_ratio_same"], args.target),
                    "seconds": time.perf_counter() - t0})
                if sel == "dmd-som" and cs_name == "I" and n == 40:
                    from mfdi_core.compression import load_default_map

                    row["equals_shipped_default_map"] = bool(np.array_equal(
                        load_default_map().sample_indices, m.sample_indices["current"]))
                entries[key] = row
                _write(out, report)
                med = r["median_ratio_same"]
                print(f"{key:24s} friction {med[0]:.2f}  SC {med[2]:.2f} {med[3]:.2f} "
                      f"{med[4]:.2f}  backlash {med[1]:.2f}", file=sys.stderr)

    # nested fisher picks: one fit gives every N
    scans = report.setdefault("fisher_scan", {})
    for cs_name, chans in CHANNEL_SETS.items():
        if cs_name in scans:
            continue
        t0 = time.perf_counter()
        n_max = min(args.scan_max, train.n_samples * len(chans))
        m = ChannelMap("fisher", n_max, channels=chans, noise=noise).fit(train.select(chans))
        order = np.asarray(m.diagnostics["greedy_order"])
        n_e = train.n_samples
        # candidate index (in chans order) -> row in the held-out I+A+B vector
        to_row = np.concatenate([np.arange(test.channels.index(c) * n_e,
                                           (test.channels.index(c) + 1) * n_e) for c in chans])
        grid = list(range(args.scan_step, n_max + 1, args.scan_step))
        scan = []
        for n in grid:
            r = scorer.ratios(to_row[order[:n]], cs_name)
            scan.append({"n_points": n, "median_ratio_same": r["median_ratio_same"],
                         "median_ratio_iab": r["median_ratio_iab"]})
        first = next((s["n_points"] for s in scan
                      if _meets(s["median_ratio_same"], args.target)), None)
        stays = None if first is None else all(
            _meets(s["median_ratio_same"], args.target) for s in scan if s["n_points"] >= first)
        scans[cs_name] = {"scan": scan, "smallest_n": first, "stays_below_after": stays,
                          "seconds": time.perf_counter() - t0}
        _write(out, report)
        print(f"fisher {cs_name}: smallest N with CRLB <= {args.target} x full (friction, SC): "
              f"{first} (stays below: {stays})", file=sys.stderr)
    report["smallest_n"] = {k: v["smallest_n"] for k, v in scans.items()}
    timing["last_run_total"] = time.perf_counter() - t_all
    _write(out, report)
    print(json.dumps({"smallest_n": report["smallest_n"], "out": str(out)}))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    mode = "crlb"
    for i, a in enumerate(argv):
        if a == "--mode" and i + 1 < len(argv):
            mode = argv[i + 1]
        elif a.startswith("--mode="):
            mode = a.split("=", 1)[1]
    if mode == "reconstruction":
        return reconstruction_main([a for a in argv if not a.startswith("--mode")
                                    and a != mode])
    if mode != "crlb":
        raise SystemExit(f"--mode must be crlb or reconstruction, got {mode!r}")
    return crlb_main(argv)


if __name__ == "__main__":
    sys.exit(main())
