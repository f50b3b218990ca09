"""``mfdi simulate``: run the HF or LF EMA model once, save ``.npz`` and/or a plot."""
from __future__ import annotations

import argparse

import numpy as np

from mfdi_core.ema.faults import FAULT_NAMES, parse_fault_vector
from mfdi_core.ema.manoeuvre import list_manoeuvres
from mfdi_core.ema.params import EMAParameters
from mfdi_core.ema.signal import rms
from mfdi_core.ema.simulation import FIDELITIES, SimulationResult, simulate


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` sub-command."""
    p = subparsers.add_parser(
        "simulate", help="simulate the EMA (HF or LF) with a fault vector",
        description="Simulate the EMA on a diagnostic manoeuvre. Fault vector order: "
        + ", ".join(f"k{i + 1} {n}" for i, n in enumerate(FAULT_NAMES)) + ".")
    p.add_argument("--fidelity", choices=FIDELITIES, default="hf")
    p.add_argument("--k", default="0,0,0,0,0,0,0",
                   help="7 comma-separated values in [0, 1] (default: nominal)")
    p.add_argument("--manoeuvre", default="default",
                   help=f"manoeuvre name or key, one of {list_manoeuvres()}")
    p.add_argument("--dt", type=float, default=None, help="integration step [s] (default: "
                   "the parameter set's dt_hf / dt_lf)")
    p.add_argument("--params", default=None, help="YAML parameter file (every key required)")
    p.add_argument("--noise-std", type=float, default=0.0, help="current-sensor noise [A]")
    p.add_argument("--seed", type=int, default=None, help="noise seed")
    p.add_argument("--out", default=None, help="write the result to this .npz file")
    p.add_argument("--plot", default=None, help="write a PNG plot (nominal overlaid)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    k = parse_fault_vector(args.k)
    params = EMAParameters.from_yaml(args.params) if args.params else None
    res = simulate(k, fidelity=args.fidelity, manoeuvre=args.manoeuvre, params=params,
                   dt=args.dt, noise_std=args.noise_std, seed=args.seed, diagnostics=True)
    print(f"{res.fidelity} {res.manoeuvre} k={np.array2string(res.k, precision=3)}: "
          f"{len(res.t)} samples, dt={res.dt:.3g} s, wall {res.wall_time_s:.3f} s "
          f"({res.t[-1] / max(res.wall_time_s, 1e-12):.1f}× real time), "
          f"I_rms={rms(res.current):.3f} A, final position {np.degrees(res.position[-1]):.3f}°")
    if args.out:
        res.to_npz(args.out)
        print(f"wrote {args.out}")
    if args.plot:
        nominal = simulate(np.zeros(len(FAULT_NAMES)), fidelity=args.fidelity,
                           manoeuvre=args.manoeuvre, params=params, dt=args.dt)
        plot_result(res, nominal, args.plot)
        print(f"wrote {args.plot}")
    return 0


def plot_result(res: SimulationResult, nominal: SimulationResult | None, path: str) -> None:
    """PNG with I (top) and position / command (bottom) versus time, nominal overlaid."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_i, ax_p) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    label = f"k = [{', '.join(f'{v:.2g}' for v in res.k)}]"
    if nominal is not None:
        ax_i.plot(nominal.t, nominal.current, color="0.6", lw=1.0, label="nominal")
        ax_p.plot(nominal.t, np.degrees(nominal.position), color="0.6", lw=1.0,
                  label="position, nominal")
    ax_i.plot(res.t, res.current, lw=1.0, label=label)
    ax_i.set_ylabel("monitored current I [A]")
    ax_i.legend(loc="upper right", fontsize=8)
    ax_p.plot(res.t, np.degrees(res.position_command), "k--", lw=1.0, label="command")
    ax_p.plot(res.t, np.degrees(res.position), lw=1.0, label=f"position, {label}")
    ax_p.set_xlabel("time [s]")
    ax_p.set_ylabel("surface position [deg]")
    ax_p.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"mfdi simulate — {res.fidelity.upper()} model, manoeuvre {res.manoeuvre}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
