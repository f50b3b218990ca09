"""``mfdi build-map`` and ``mfdi build-database``: the offline compression from the command line.

``mfdi build-map --manoeuvre default --samples 100 --seed 0 --out PATH`` simulates the fault
database (scaled LHS, HF model, in parallel) and fits the encoding map; with the defaults it
reproduces the shipped ``mfdi_core/data/encoding_map_default.json`` byte for byte (the fit and the
simulations are deterministic and independent of ``--workers``).
"""
from __future__ import annotations

import argparse
import time

from mfdi_core.compression.database import FaultDatabase, build_database
from mfdi_core.compression.dmd import DEFAULT_ENERGY
from mfdi_core.compression.encoder import DEFAULT_N_POINTS, DEFAULT_SELECTOR, SELECTORS, EncodingMap
from mfdi_core.progress import Progress


def _db_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--manoeuvre", default="default", help="diagnostic manoeuvre (default: default)")
    p.add_argument("--samples", type=int, default=100, help="HF simulations n_s (default: 100)")
    p.add_argument("--seed", type=int, default=0, help="scaled-LHS seed (default: 0)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address for the simulations (default: $MFDI_SCHEDULER, "
                   "else a local process pool)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``build-map`` and ``build-database`` to the ``mfdi`` command line."""
    p = subparsers.add_parser("build-map", help="build an encoding map (DMD-SOM compression)",
                              description="Simulate the fault database and fit the encoding map "
                              "(two-stage DMD-SOM compression, or a baseline selector).")
    _db_args(p)
    p.add_argument("--out", required=True, help="output map file (.json)")
    p.add_argument("--selector", choices=SELECTORS, default=DEFAULT_SELECTOR)
    p.add_argument("--points", type=int, default=DEFAULT_N_POINTS,
                   help=f"number of retained samples n_p (default: {DEFAULT_N_POINTS})")
    p.add_argument("--energy", type=float, default=DEFAULT_ENERGY,
                   help=f"cumulative-energy threshold for n_w (default: {DEFAULT_ENERGY})")
    p.add_argument("--database", default=None,
                   help="keep the fault database in this .npz (resumable; reused if complete)")
    p.set_defaults(func=_build_map)

    q = subparsers.add_parser("build-database", help="simulate a fault database (resumable)",
                              description="Simulate HF signals over a scaled Latin hypercube of "
                              "incipient faults and save them (resumes an interrupted build).")
    _db_args(q)
    q.add_argument("--out", required=True, help="output database file (.npz)")
    q.set_defaults(func=_build_database)


def _database(args: argparse.Namespace, path: str | None) -> FaultDatabase:
    report = Progress(args.samples, "simulated")
    state = {"done": 0}

    def progress(done: int, total: int) -> None:
        report.update(done - state["done"])
        state["done"] = done

    return build_database(args.manoeuvre, args.samples, args.seed, workers=args.workers,
                          path=path, progress=progress, scheduler=args.scheduler)


def _build_map(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    db = _database(args, args.database)
    t1 = time.perf_counter()
    m = EncodingMap(args.selector, args.points, energy=args.energy).fit(db)
    t2 = time.perf_counter()
    m.save(args.out)
    print(f"map_id {m.map_id}  selector {m.selector}  manoeuvre {m.manoeuvre}  "
          f"points {m.n_points}/{m.n_samples}  n_w {m.n_w}  database {t1 - t0:.1f} s  "
          f"fit {t2 - t1:.2f} s  -> {args.out}")
    return 0


def _build_database(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    db = _database(args, args.out)
    print(f"{db.n_s} signals of {db.n_e} samples ({db.manoeuvre}, model {db.model_version}) "
          f"in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0
