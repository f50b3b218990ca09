"""``mfdi identify``, ``mfdi campaign`` and ``mfdi plot-campaign`` (fault identification)."""
from __future__ import annotations

import argparse
import json

import numpy as np

from mfdi_core.bayes.loop import METHODS
from mfdi_core.fdi.diagnoser import LOCAL_OBSERVATIONS


def _methods(text: str) -> list[str]:
    from mfdi_core.fdi.campaign import parse_method

    ms = [m.strip() for m in text.split(",") if m.strip()]
    if not ms:
        raise argparse.ArgumentTypeError("no method given")
    for m in ms:
        try:
            parse_method(m)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return ms


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``identify``, ``campaign``, ``identifiability`` and ``plot-campaign``
    sub-commands."""
    _add_identify(subparsers)
    _add_campaign(subparsers)
    _add_identifiability(subparsers)
    pc = subparsers.add_parser("plot-campaign", help="Fig. 5 analogue and table of medians")
    pc.add_argument("dir")
    pc.set_defaults(func=run_plot)


def _add_identify(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("identify", help="identify the fault vector behind one HF signal",
                              description="Numerical case: the reference is the HF model at "
                              "--k; prints the DiagnosisResult as JSON.")
    p.add_argument("--k", required=True, help="true fault vector (7 comma-separated values)")
    p.add_argument("--method", choices=METHODS, default="nm-mfei")
    p.add_argument("--budget", type=_positive, default=60.0, help="HF-equivalent evaluations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map", default=None, help="encoding map JSON (default: shipped map, or "
                   "<stem>.map.json beside --params)")
    p.add_argument("--params", default=None, metavar="YAML",
                   help="EMA parameter file of the unit (reference and models; default: "
                   "nominal); a map built with other parameters is refused")
    p.add_argument("--q", type=int, default=1, help="candidates per iteration (batch)")
    p.add_argument("--refine", type=int, default=0, help="HF evaluations of a final local "
                   "Nelder–Mead refinement (reported separately)")
    p.add_argument("--history", action="store_true", help="include the full history")
    p.add_argument("--local", choices=LOCAL_OBSERVATIONS, default="full",
                   help="local stage on full I + phases (default), full I, the map's values, "
                   "or none (the paper's scheme alone, no uncertainty)")
    p.add_argument("--local-budget", type=int, default=800, help="HF runs of the local stage")
    p.add_argument("--reference", choices=("independent", "same"), default="independent",
                   help="independent: another switching realisation plus --sensor-noise "
                   "(default); same: the model's own run (the paper's numerical case)")
    p.add_argument("--sensor-noise", type=float, default=0.02, metavar="A",
                   help="sensor noise sd of an independent reference [A] (0.02)")
    p.add_argument("--workers", type=int, default=None, help="processes of the local stage")
    p.set_defaults(func=run_diagnose)


def _add_campaign(subparsers: argparse._SubParsersAction) -> None:
    c = subparsers.add_parser("campaign", help="every method on scaled-LHS faults (paper §V)",
                              description="Resumable: one JSON line per finished run in "
                              "OUT/runs.jsonl; rerun the same command to continue.")
    c.add_argument("--faults", type=int, default=50)
    c.add_argument("--methods", type=_methods, default=list(METHODS),
                   help="comma-separated: ego, mfei, nm-mfei, each optionally +local (the "
                   "local stage), and least-squares (scipy TRF peer)")
    c.add_argument("--reference", choices=("independent", "same"), default="independent",
                   help="independent: another switching realisation plus --sensor-noise "
                   "(honest, default); same: the model's own run (the paper's protocol)")
    c.add_argument("--sensor-noise", type=float, default=0.02, metavar="A",
                   help="sensor noise sd of independent references [A] (0.02)")
    c.add_argument("--local-observation", choices=("full", "current", "map"), default="full",
                   help="what the local stage compares: full I + phases (default), full I, "
                   "or the map's values")
    c.add_argument("--local-budget", type=int, default=800,
                   help="HF runs of the local stage (and extra budget of least-squares)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--budget", type=_positive, default=60.0)
    c.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    c.add_argument("--map", default=None, help="encoding map JSON (default: shipped map, or "
                   "the unit's with --params)")
    c.add_argument("--params", default=None, metavar="YAML",
                   help="the unit's EMA parameter file (mfdi calibrate): references, models and "
                   "bounds use it; its map is <stem>.map.json beside it unless --map")
    c.add_argument("--max-runs", type=int, default=None, help="stop after this many new runs")
    c.add_argument("--costs", type=parse_costs, default=None, metavar="LF,HF",
                   help="fixed relative model costs (reproducible runs; default: measured)")
    c.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (default: $MFDI_SCHEDULER, else local pool)")
    c.add_argument("--out", required=True)
    c.set_defaults(func=run_campaign_cmd)


def _add_identifiability(subparsers: argparse._SubParsersAction) -> None:
    ic = subparsers.add_parser(
        "identifiability", help="Cramér–Rao bound per fault at k for a map or the full signal",
        description="Jacobian of the expected HF signal (central differences, each side the "
        "mean of --realisations switching realisations), Fisher information F = JᵀΣ⁻¹J with "
        "the noise model (reference realisation + model realisation + sensor noise), and the "
        "Cramér–Rao sd sqrt(diag F⁻¹)/√M of every fault (docs/identifiability.md §3).")
    ic.add_argument("--k", required=True, help="fault vector (7 comma-separated values)")
    src = ic.add_mutually_exclusive_group()
    src.add_argument("--map", default=None, help="encoding map JSON (default: shipped map)")
    src.add_argument("--full", action="store_true", help="the full 2 kHz signal instead")
    ic.add_argument("--channels", default="current", metavar="C[,C]",
                    help="with --full: channels kept (current, phase_a, phase_b, phase_c; "
                    "default current)")
    ic.add_argument("--manoeuvres", type=int, default=1, metavar="M",
                    help="independent manoeuvres of one health state (sd / sqrt(M))")
    ic.add_argument("--sensor-noise", type=float, default=0.02, metavar="A",
                    help="sensor noise sd per sample [A] (0.02)")
    ic.add_argument("--model-realisations", type=int, default=1, metavar="R",
                    help="HF runs the model prediction averages (0 = noise-free; 1)")
    ic.add_argument("--realisations", type=int, default=8,
                    help="realisations per side of each central difference (8; the bound's "
                    "J-noise correction needs many where the information is small: for the "
                    "40-point map use 16+, its friction bound measured 0.027 with 8 and "
                    "0.0098 with 16)")
    ic.add_argument("--step", type=float, default=0.05, help="central-difference step (0.05)")
    ic.add_argument("--measured", action="store_true",
                    help="also the bound under the noise as the HF model makes it "
                    "(references.measured_bound: J from 160 design runs, the switching noise "
                    "along the fault signatures from 40 replicate runs; JSON measured_sd): "
                    "the per-sample model's bound is 1.5–4x too small for the short circuits "
                    "and the eccentricity on I + phases")
    ic.add_argument("--workers", type=int, default=None)
    ic.add_argument("--json", action="store_true", help="print JSON (names, crlb_sd, sigma)")
    ic.set_defaults(func=run_identifiability)


def parse_costs(text: str) -> list[float]:
    """argparse type of ``--costs LF,HF``: two finite positive relative costs."""
    try:
        costs = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"costs must be two numbers LF,HF, got {text!r}") from None
    if len(costs) != 2 or not all(np.isfinite(c) and c > 0 for c in costs):
        raise argparse.ArgumentTypeError(f"costs must be two positive numbers LF,HF, got {text!r}")
    return costs


def run_diagnose(args: argparse.Namespace) -> int:
    from mfdi_core.compression import EncodingMap
    from mfdi_core.ema.faults import parse_fault_vector
    from mfdi_core.fdi import (
        Diagnoser,
        in_process_local_stage,
        in_process_models,
        local_observation,
    )
    from mfdi_core.fdi.references import make_reference

    if not (np.isfinite(args.sensor_noise) and args.sensor_noise >= 0):
        raise ValueError(f"--sensor-noise must be >= 0 A, got {args.sensor_noise}")
    if args.local_budget < 1:
        raise ValueError(f"--local-budget must be >= 1, got {args.local_budget}")
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(args.params, args.map)
    emap, params = unit.encoding_map, unit.params
    if not isinstance(emap, EncodingMap):
        raise ValueError(f"{unit.map_path}: identify needs an I-only encoding map")
    k = np.asarray(parse_fault_vector(args.k), float)
    models = in_process_models(emap, params)
    obs = local_observation(args.local, emap)
    views = {"map": emap} if obs is None else {"map": emap, "local": obs}
    ref = make_reference(k, views, args.reference, args.sensor_noise, params=params,
                         manoeuvre=emap.manoeuvre.split("@")[0])
    stage = None
    if obs is not None:
        stage = in_process_local_stage(obs, params=params, workers=args.workers,
                                       sensor_sd=ref.sensor_sd, max_evals=args.local_budget)
        if ref.kind == "same":
            from dataclasses import replace

            stage.noise = replace(stage.noise, reference_switching=False)
    res = Diagnoser(emap, models, method=args.method, budget=args.budget, seed=args.seed,
                    q=args.q, refine_evals=args.refine, local_stage=stage).diagnose(
                        ref.values["map"], ref.values.get("local"))
    d = res.to_dict()
    d["reference"] = {"kind": ref.kind, "sensor_sd": ref.sensor_sd,
                      "realisation": ref.realisation, "k_true": k.tolist()}
    if not args.history:
        d.pop("history")
        d.pop("overhead")
    print(json.dumps(d, indent=2))
    return 0


def run_identifiability(args: argparse.Namespace) -> int:
    from mfdi_core.compression import EncodingMap, load_default_map
    from mfdi_core.compression.channels import FullSignal
    from mfdi_core.ema.faults import parse_fault_vector
    from mfdi_core.fdi.identifiability import NoiseModel, identifiability

    if args.manoeuvres < 1:
        raise ValueError(f"--manoeuvres must be >= 1, got {args.manoeuvres}")
    if not (np.isfinite(args.sensor_noise) and args.sensor_noise >= 0):
        raise ValueError(f"--sensor-noise must be >= 0 A, got {args.sensor_noise}")
    if args.model_realisations < 0 or args.realisations < 1:
        raise ValueError("--model-realisations must be >= 0 and --realisations >= 1")
    emap = FullSignal.of(channels=args.channels) \
        if args.full else (load_default_map() if args.map is None
                           else EncodingMap.load(args.map))
    noise = NoiseModel(sensor_sd=args.sensor_noise, model_realisations=args.model_realisations)
    res = identifiability(parse_fault_vector(args.k), emap, manoeuvres=args.manoeuvres,
                          noise=noise, step=args.step, realisations=args.realisations,
                          workers=args.workers)
    d = res.to_dict()
    measured = None
    if args.measured:
        from dataclasses import replace

        from mfdi_core.fdi.references import measured_bound

        measured = measured_bound(res.k, emap, replace(noise, reference_manoeuvres=args.manoeuvres),
                                  workers=args.workers)
        d["measured_sd"] = [float(x) if np.isfinite(x) else None for x in measured]
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    what = (f"full signal {'+'.join(emap.channels)}" if args.full else f"map {emap.map_id}")
    print(f"Cramér–Rao bound at k = {np.round(res.k, 4).tolist()} ({what}, "
          f"{res.n_values} values, M = {res.manoeuvres})")
    for i, (name, k, sd) in enumerate(zip(res.names, res.k, res.crlb_sd, strict=True)):
        rel = f"{100 * sd / k:6.1f} %" if k > 0.02 and np.isfinite(sd) else "     -  "
        extra = "" if measured is None else f"   measured noise: sd >= {measured[i]:8.5f}"
        print(f"  {name:<22} k = {k:6.3f}   sd >= {sd:8.5f}   ({rel} of k){extra}")
    return 0


def run_campaign_cmd(args: argparse.Namespace) -> int:
    from mfdi_core.fdi.campaign import run_campaign
    from mfdi_core.fdi.campaign_report import format_table, summarize

    runs = run_campaign(args.out, n_faults=args.faults, methods=args.methods, seed=args.seed,
                        budget=args.budget, workers=args.workers, map_path=args.map,
                        max_runs=args.max_runs, progress=True, scheduler=args.scheduler,
                        reference=args.reference, sensor_noise=args.sensor_noise,
                        local_observation=args.local_observation,
                        local_budget=args.local_budget, params_path=args.params,
                        options={"costs": args.costs} if args.costs else None)
    print(format_table(summarize(runs)))
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from mfdi_core.fdi.campaign_report import format_table, plot_campaign

    summary = plot_campaign(args.dir)
    print(format_table(summary))
    print(f"wrote {args.dir}/fig_campaign.png, summary.json, table.md")
    return 0
