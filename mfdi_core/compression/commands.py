"""``mfdi build-map`` and ``mfdi build-database``: the offline compression from the command line.

``mfdi build-map --manoeuvre default --samples 100 --seed 0 --out PATH`` simulates the fault
database (scaled LHS, HF model, in parallel) and fits the encoding map; with the defaults it
reproduces the shipped ``mfdi_core/data/encoding_map_default.json`` byte for byte (the fit and the
simulations are deterministic and independent of ``--workers``).

Multi-channel maps (:class:`~mfdi_core.compression.channel_map.ChannelMap`, I plus phase
currents): ``mfdi build-map --selector fisher --channels current,phase_a,phase_b --points N
--out PATH`` computes Jacobians of the expected signal at ``--fisher-faults`` scaled-LHS faults
(``--seed``; ``--realisations`` per side, ``--step``; cached and resumed in ``--jacobians``) and
picks the N values of largest Fisher information (greedy D-optimal). ``--selector
dmd-som|qdeim|uniform`` with more than the ``current`` channel fits that selector channel by
channel on ``--samples`` HF runs (N split evenly). ``--selector fisher`` with ``--channels
current`` gives an I-only channel map. The I-only ``dmd-som|qdeim|uniform`` builds are unchanged.
"""
from __future__ import annotations

import argparse
import time
from typing import Any

from mfdi_core.compression.channel_map import CHANNEL_SELECTORS, ChannelMap
from mfdi_core.compression.channels import build_channel_databases, parse_channels
from mfdi_core.compression.database import FaultDatabase, build_database
from mfdi_core.compression.dmd import DEFAULT_ENERGY
from mfdi_core.compression.encoder import DEFAULT_N_POINTS, DEFAULT_SELECTOR, EncodingMap
from mfdi_core.compression.fisher import DEFAULT_EPS
from mfdi_core.compression.jacobians import (
    DEFAULT_FISHER_FAULTS,
    DEFAULT_REALISATIONS,
    DEFAULT_STEP,
    build_jacobians,
)
from mfdi_core.progress import Progress


def _db_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--manoeuvre", default="default", help="diagnostic manoeuvre (default: default)")
    p.add_argument("--samples", type=int, default=100, help="HF simulations n_s (default: 100)")
    p.add_argument("--seed", type=int, default=0, help="scaled-LHS seed (default: 0)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address for the simulations (default: $MFDI_SCHEDULER, "
                   "else a local process pool)")
    p.add_argument("--params", default=None, metavar="YAML",
                   help="EMA parameter file of the unit (default: the nominal set); the map "
                   "records its hash and a diagnosis refuses models with other parameters")


def _params(args: argparse.Namespace) -> Any:
    from mfdi_core.ema.params import EMAParameters

    return EMAParameters.from_yaml(args.params) if args.params else None


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``build-map`` and ``build-database`` to the ``mfdi`` command line."""
    p = subparsers.add_parser("build-map", help="build an encoding map (DMD-SOM compression)",
                              description="Simulate the fault database and fit the encoding map "
                              "(two-stage DMD-SOM compression, or a baseline selector).")
    _db_args(p)
    p.add_argument("--out", required=True, help="output map file (.json)")
    p.add_argument("--selector", choices=CHANNEL_SELECTORS, default=DEFAULT_SELECTOR,
                   help=f"point selector (default: {DEFAULT_SELECTOR}); fisher = greedy "
                   "D-optimal on Jacobians of the expected signal (a channel map)")
    p.add_argument("--channels", default="current", metavar="C[,C]",
                   help="channels to keep: current, phase_a, phase_b, phase_c (default: "
                   "current; more than current, or --selector fisher, writes a channel map)")
    p.add_argument("--points", type=int, default=DEFAULT_N_POINTS,
                   help=f"number of retained samples n_p (default: {DEFAULT_N_POINTS})")
    p.add_argument("--energy", type=float, default=DEFAULT_ENERGY,
                   help=f"cumulative-energy threshold for n_w (default: {DEFAULT_ENERGY})")
    p.add_argument("--database", default=None,
                   help="keep the fault database in this .npz (resumable; reused if complete)")
    f = p.add_argument_group("fisher selector")
    f.add_argument("--fisher-faults", type=int, default=DEFAULT_FISHER_FAULTS, metavar="F",
                   help="scaled-LHS training faults (seed --seed) at which J is computed "
                   f"(default: {DEFAULT_FISHER_FAULTS}; 14 x --realisations HF runs each)")
    f.add_argument("--realisations", type=int, default=DEFAULT_REALISATIONS, metavar="R",
                   help=f"HF realisations per side of each central difference "
                   f"(default: {DEFAULT_REALISATIONS})")
    f.add_argument("--step", type=float, default=DEFAULT_STEP,
                   help=f"central-difference step in k (default: {DEFAULT_STEP})")
    f.add_argument("--sensor-noise", type=float, default=0.02, metavar="A",
                   help="sensor noise sd of the noise model (default: 0.02 A)")
    f.add_argument("--model-realisations", type=int, default=1, metavar="R",
                   help="HF runs averaged by the model prediction in the noise model "
                   "(default: 1; 0 = noise-free model)")
    f.add_argument("--eps", type=float, default=DEFAULT_EPS,
                   help=f"relative regularisation of log det (default: {DEFAULT_EPS})")
    f.add_argument("--jacobians", default=None, metavar="PATH",
                   help="keep the training Jacobians in this .npz (resumable; reused)")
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
                          path=path, progress=progress, scheduler=args.scheduler,
                          params=_params(args))


def _build_map(args: argparse.Namespace) -> int:
    channels = parse_channels(args.channels)
    if args.selector == "fisher" or channels != ("current",):
        return _build_channel_map(args, channels)
    t0 = time.perf_counter()
    db = _database(args, args.database)
    t1 = time.perf_counter()
    m = EncodingMap(args.selector, args.points, energy=args.energy).fit(db)
    t2 = time.perf_counter()
    m.save(args.out)
    print(f"map_id {m.map_id}  selector {m.selector}  manoeuvre {m.manoeuvre}  "
          f"points {m.n_points}/{m.n_samples}  n_w {m.n_w}  database {t1 - t0:.1f} s  "
          f"fit {t2 - t1:.2f} s  parameters {m.params_hash[:12]}  -> {args.out}")
    return 0


def _build_channel_map(args: argparse.Namespace, channels: tuple[str, ...]) -> int:
    if args.scheduler is not None:
        raise ValueError("--scheduler is supported for I-only maps only; channel maps use the "
                         "local process pool (--workers)")
    t0 = time.perf_counter()
    if args.selector == "fisher":
        from mfdi_core.ema.noise_model import NoiseModel

        if args.model_realisations < 0:
            raise ValueError("--model-realisations must be >= 0")
        report = Progress(args.fisher_faults, "Jacobians")
        state = {"done": 0}

        def progress(done: int, total: int) -> None:
            report.update(done - state["done"])
            state["done"] = done

        training = build_jacobians(args.manoeuvre, args.fisher_faults, args.seed, channels,
                                   step=args.step, realisations=args.realisations,
                                   workers=args.workers, path=args.jacobians,
                                   progress=progress, params=_params(args))
        noise = NoiseModel(sensor_sd=args.sensor_noise,
                           model_realisations=args.model_realisations)
        m = ChannelMap("fisher", args.points, channels=channels, eps=args.eps, noise=noise)
        what = f"{args.fisher_faults} training Jacobians"
    else:
        training = build_channel_databases(args.manoeuvre, args.samples, args.seed, channels,
                                           workers=args.workers, path=args.database,
                                           params=_params(args))
        m = ChannelMap(args.selector, args.points, channels=channels,
                       options={"energy": args.energy})
        what = f"database of {args.samples}"
    t1 = time.perf_counter()
    m.fit(training)
    t2 = time.perf_counter()
    m.save(args.out)
    per = ", ".join(f"{c} {len(v)}" for c, v in m.sample_indices.items())
    print(f"map_id {m.map_id}  selector {m.selector}  manoeuvre {m.manoeuvre}  "
          f"points {m.n_points} ({per})  {what} {t1 - t0:.1f} s  fit {t2 - t1:.2f} s  "
          f"parameters {m.params_hash[:12]}  -> {args.out}")
    return 0


def _build_database(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    db = _database(args, args.out)
    print(f"{db.n_s} signals of {db.n_e} samples ({db.manoeuvre}, model {db.model_version}) "
          f"in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0
