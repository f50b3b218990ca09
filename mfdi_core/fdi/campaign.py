"""Identification campaigns (seed paper §V): every method on every scaled-LHS fault.

``run_campaign(out_dir, n_faults, methods, seed, budget, ...)``:

* faults k*_j = ``scaled_lhs(n_faults, seed)`` (incipient faults, ``docs/models.md`` §8);
* reference ŷ(k*_j) = encoding-map values of the **HF** model at k*_j (numerical case);
* every (fault, method) run is one :class:`~mfdi_core.fdi.Diagnoser` call with its own seed
  ``seed * 100003 + j`` (the same design seed for every method on a fault), executed through
  :func:`mfdi_core.parallel.map_ordered` (one pool for the whole campaign);
* each finished run appends its line to ``runs.jsonl`` (one JSON line per run), so
  an interrupted campaign resumes where it stopped: runs already in the file are skipped; the
  campaign configuration is stored in ``campaign.json`` and a resume with a different one is
  refused (``ValueError``).

Each line holds the fault, the method, k̃, e(k_i) (eq. 22), δ* (eq. 23), wall time, model time,
evaluations per fidelity, spent HF-equivalent budget, stop reason and a compact *trace*: one row
per HF improvement ``(elapsed_s, spent, δ*, e(k_i)...)`` used by the Fig. 5 analogue.

The summary, the table and the figures of a campaign: :mod:`mfdi_core.fdi.campaign_report`.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.ema.faults import FAULT_NAMES
from mfdi_core.fdi.discrepancy import relative_error
from mfdi_core.fdi.fit_coordinates import PHASE, circular_difference
from mfdi_core.parallel import default_workers, map_ordered, resolve_scheduler
from mfdi_core.sampling import scaled_lhs

RUNS_FILE = "runs.jsonl"
CONFIG_FILE = "campaign.json"
CRLB_FILE = "crlb.jsonl"
#: The peer estimator's method name (``references.least_squares_peer``).
PEER = "least-squares"
#: e(k_i) only where k_i* exceeds this (below it the ratio measures nothing,
#: ``docs/identifiability.md`` §4).
E_K_FLOOR = 0.02
#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054


def parse_method(method: str) -> tuple[str, bool]:
    """``"ego"`` / ``"nm-mfei+local"`` / ``"least-squares"`` → (global method, local stage?)."""
    from mfdi_core.bayes.loop import METHODS

    if method == PEER:
        return PEER, False
    base, _, suffix = method.partition("+")
    if base not in METHODS or suffix not in ("", "local"):
        raise ValueError(f"unknown method {method!r}; choose from "
                         f"{', '.join(list(METHODS) + [m + '+local' for m in METHODS])}, {PEER}")
    return base, suffix == "local"


def _observations(item: dict[str, Any]) -> tuple[Any, dict[str, Any], Any]:
    """(map, observations by kind, unit parameters) of a run: the nominal set and the shipped
    map, or the unit's file (``params_path``) and its map; a parameter/map mismatch is refused
    (:func:`~mfdi_core.fdi.unit.load_unit`)."""
    from mfdi_core.fdi.diagnoser import local_observation
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(item.get("params_path"), item["map_path"])
    emap = unit.encoding_map
    return (emap, {kind: local_observation(kind, emap) for kind in ("map", "full", "current")},
            unit.params)


def _crlb(item: dict[str, Any], signal: str, observation: Any, noise: Any,
          measured: bool = True, params: Any = None) -> list[float]:
    """Bound of the fault for one signal kind, cached in ``crlb.jsonl`` of the campaign: under
    the noise measured along the fault signatures (:func:`~mfdi_core.fdi.references.
    measured_bound`, what the campaign's |error|/CRLB uses), or with ``measured=False`` under
    the per-sample noise model (:func:`~mfdi_core.fdi.references.crlb_for`, reported beside)."""
    from mfdi_core.fdi.references import crlb_for, measured_bound

    path = Path(item["runs_path"]).parent / CRLB_FILE if item.get("runs_path") else None
    key = f"{signal}/R{noise.model_realisations}" + ("/measured" if measured else "")
    if path is not None and path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("fault") == item["fault"] and rec.get("signal") == key:
                return [as_float(x) for x in rec["crlb_sd"]]
    bound = measured_bound if measured else crlb_for
    sd = bound(np.asarray(item["k_true"]), observation, noise, params=params).tolist()
    if path is not None:
        _append_line(str(path), {"fault": item["fault"], "signal": key, "crlb_sd": sd}, False)
    return sd


def _run_one(item: dict[str, Any]) -> dict[str, Any]:
    from mfdi_core.ema.params import default_parameters, parameter_hash
    from mfdi_core.fdi import Diagnoser, in_process_local_stage, in_process_models
    from mfdi_core.fdi.identifiability import NoiseModel
    from mfdi_core.fdi.references import least_squares_peer, make_reference

    emap, obs, params = _observations(item)
    k_true = np.asarray(item["k_true"], float)
    ref = make_reference(k_true, obs, item.get("reference", "same"),
                         item.get("sensor_noise", 0.0), item["fault"], params=params,
                         manoeuvre=emap.manoeuvre.split("@")[0])
    base, local = parse_method(item["method"])
    local_obs = item.get("local_observation", "full")
    sensor = ref.sensor_sd
    indep = ref.kind == "independent"
    rec: dict[str, Any] = {"fault": item["fault"], "method": item["method"],
                           "k_true": k_true.tolist(), "reference": ref.kind,
                           "params_hash": parameter_hash(params or default_parameters())}
    if base == PEER:
        noise = NoiseModel(sensor_sd=sensor, model_realisations=1, reference_switching=indep)
        from mfdi_core.fdi.identifiability import value_channels

        sd = noise.value_sd(value_channels(obs[local_obs]))
        t0 = time.perf_counter()
        peer = least_squares_peer(ref.values[local_obs], obs[local_obs], sd,
                                  hf_budget=int(item["budget"] + item.get("local_budget", 0)),
                                  lf_reference=ref.values["current"], params=params)
        k_est, k_std, wall = peer.k, peer.k_std, time.perf_counter() - t0
        interval = (None, None)
        signal, crlb_noise = local_obs, noise
        rec.update(delta=None, wall_s=wall, model_s=None, evaluations=[peer.lf_runs,
                   peer.hf_runs], failed=[0, 0], spent=float(peer.hf_runs),
                   stop_reason="budget", iterations=0, costs=None, trace=[],
                   adequacy={"chi2_ratio": peer.chi2_ratio})
        names = list(FAULT_NAMES)
    else:
        models = in_process_models(emap, params)
        stage = None
        if local:
            stage = in_process_local_stage(obs[local_obs], params=params, workers=1,
                                           sensor_sd=sensor,
                                           max_evals=int(item.get("local_budget", 800)))
            stage.noise = replace(stage.noise, reference_switching=indep)
        diag = Diagnoser(emap, models, method=base, budget=item["budget"],
                         seed=item["run_seed"], local_stage=stage, **item["options"])
        res = diag.diagnose(ref.values["map"], ref.values[local_obs] if local else None)
        trace = _trace(res.history, len(models) - 1, k_true)
        k_est, k_std = res.k, res.k_std
        interval = (res.k_low, res.k_high)
        if local:
            signal = local_obs
            crlb_noise = NoiseModel(sensor_sd=sensor, model_realisations=stage.model_runs,
                                    reference_switching=indep)
        else:
            signal = "map"
            crlb_noise = NoiseModel(sensor_sd=sensor, model_realisations=1,
                                    reference_switching=indep)
        names = list(res.names)
        rec.update(delta=res.discrepancy, wall_s=res.elapsed_s, model_s=res.model_cost_s,
                   evaluations=res.evaluations, failed=res.failed_evaluations, spent=res.spent,
                   stop_reason=res.stop_reason, iterations=res.iterations,
                   costs=res.to_dict()["costs"], trace=trace,
                   global_k=None if res.global_k is None else res.global_k.tolist(),
                   local_evaluations=res.local_evaluations, local_stop=res.local_stop,
                   adequacy=res.adequacy, refined_delta=res.refined_discrepancy,
                   refined_e_k=None if res.refined_k is None
                   else relative_error(k_true, res.refined_k).tolist())
    crlb = (np.asarray(_crlb(item, signal, obs[signal], crlb_noise, params=params), float)
            if indep else None)
    rec.update(names=names, k_est=None if k_est is None else np.asarray(k_est).tolist(),
               **error_metrics(k_true, k_est, k_std, crlb, *interval))
    if indep and k_est is not None:  # the per-sample noise model's bound, for comparison
        white = np.asarray(_crlb(item, signal, obs[signal], crlb_noise, measured=False,
                                 params=params), float)
        rec["crlb_white_sd"] = white.tolist()
        rec["error_over_crlb_white"] = (np.asarray(rec["abs_error"]) / white).tolist()
    rec["signal"] = signal
    return rec


def _trace(history: list[dict[str, Any]], top: int, k_true: np.ndarray) -> list[list[float]]:
    """One row per improvement of δ at the top fidelity: (elapsed_s, spent, δ*, e(k_i)...)."""
    trace = []
    best = np.inf
    for h in history:
        if h["ok"] and h["fidelity"] == top and h["delta"] < best:
            best = h["delta"]
            trace.append([h["elapsed_s"], h["spent"], best]
                         + relative_error(k_true, h["k"]).tolist())
    return trace


def error_metrics(k_true: np.ndarray, k_est: np.ndarray | None, k_std: np.ndarray | None,
                  crlb: np.ndarray | None, k_low: np.ndarray | None = None,
                  k_high: np.ndarray | None = None) -> dict[str, Any]:
    """|error|, e(k_i) (only where k_i* > ``E_K_FLOOR``), |error|/CRLB, 95 % coverage.

    Coverage is of the reported interval ``k_low … k_high`` when given, else k ± 1.96 sd.
    """
    if k_est is None:
        return {"abs_error": None, "e_k": None, "error_over_crlb": None, "covered": None,
                "k_std": None, "crlb_sd": None}
    diff = circular_difference(k_est, k_true)  # k7 is an angle: wrapped
    err = np.abs(diff)
    e = np.where(k_true > E_K_FLOOR, relative_error(k_true, k_true + diff), np.nan)
    out: dict[str, Any] = {"abs_error": err.tolist(), "e_k": e.tolist(),
                           "crlb_sd": None if crlb is None else crlb.tolist(),
                           "error_over_crlb": None if crlb is None else (err / crlb).tolist(),
                           "k_std": None, "covered": None}
    if k_std is not None and np.all(np.isfinite(k_std)):
        k_est = np.asarray(k_est, float)
        half = np.minimum(Z95 * np.asarray(k_std, float), 0.5)
        lo = np.clip(k_est - half, 0.0, 1.0) if k_low is None else np.array(k_low, float)
        hi = np.clip(k_est + half, 0.0, 1.0) if k_high is None else np.array(k_high, float)
        if k_low is None or k_high is None:
            lo[PHASE], hi[PHASE] = k_est[PHASE] - half[PHASE], k_est[PHASE] + half[PHASE]
        out["k_std"] = np.asarray(k_std).tolist()
        covered = (k_true >= lo - 1e-12) & (k_true <= hi + 1e-12)
        # the phase's interval is an arc (k_low … k_high read modulo 1)
        covered[PHASE] = bool(np.mod(k_true[PHASE] - lo[PHASE], 1.0)
                              <= hi[PHASE] - lo[PHASE] + 1e-12)
        out["covered"] = covered.tolist()
    return out


def json_safe(obj: Any) -> Any:
    """``obj`` with non-finite floats as JSON can hold them (NaN → null, ±inf → "inf")."""
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def load_runs(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """Finished runs of a campaign directory (a torn last line is ignored)."""
    path = Path(out_dir) / RUNS_FILE
    runs = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                runs.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return runs


def run_campaign(out_dir: str | os.PathLike, n_faults: int = 50,
                 methods: Sequence[str] = ("ego", "mfei", "nm-mfei"), seed: int = 0,
                 budget: float = 60.0, workers: int | None = None, map_path: str | None = None,
                 options: dict[str, Any] | None = None, max_runs: int | None = None,
                 progress: bool = False, scheduler: str | None = None,
                 reference: str = "independent", sensor_noise: float = 0.02,
                 local_observation: str = "full", local_budget: int = 800,
                 params_path: str | None = None) -> list[dict[str, Any]]:
    """Run (or resume) a campaign; return every finished run (see module docstring).

    ``scheduler`` (or ``$MFDI_SCHEDULER``) runs the diagnoses on a Dask cluster; every run has
    its own seed, so results do not depend on where it ran. Runs finished on the cluster are
    appended to ``runs.jsonl`` by this process as they arrive. ``params_path``: the unit's
    parameter file (``mfdi calibrate``); references, models and bounds use it, and the map
    defaults to its ``<stem>.map.json`` (a map of other parameters is refused before any run)."""
    from mfdi_core.fdi.references import REFERENCE_KINDS

    if n_faults < 1:
        raise ValueError(f"n_faults must be >= 1, got {n_faults}")
    methods = list(methods)
    if not methods:
        raise ValueError("no methods given")
    for m in methods:
        parse_method(m)
    if reference not in REFERENCE_KINDS:
        raise ValueError(f"reference must be one of {', '.join(REFERENCE_KINDS)}, "
                         f"got {reference!r}")
    if not (np.isfinite(sensor_noise) and sensor_noise >= 0):
        raise ValueError(f"sensor_noise must be >= 0 A, got {sensor_noise}")
    if local_observation not in ("full", "map", "current"):
        raise ValueError("local_observation must be full (I + phases), current or map, got "
                         f"{local_observation!r}")
    if not (np.isfinite(budget) and budget > 0):
        raise ValueError(f"budget must be positive, got {budget}")
    if params_path is not None:  # refuse a missing file or a parameter/map mismatch up front
        from mfdi_core.fdi.unit import load_unit

        load_unit(params_path, map_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = {"n_faults": int(n_faults), "methods": methods, "seed": int(seed),
              "budget": float(budget), "map_path": map_path, "options": options or {},
              "reference": reference, "sensor_noise": float(sensor_noise),
              "local_observation": local_observation, "local_budget": int(local_budget),
              "params_path": None if params_path is None else str(params_path)}
    cfg_path = out / CONFIG_FILE
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        same = {k: old.get(k) for k in config if k not in ("n_faults", "methods")}
        mine = {k: config[k] for k in same}
        if same != mine:
            raise ValueError(f"{out} holds a campaign with another configuration "
                             f"({same} != {mine}); use another --out directory")
        config["n_faults"] = max(config["n_faults"], int(old.get("n_faults", 0)))
        config["methods"] = list(dict.fromkeys(list(old.get("methods", [])) + methods))
    cfg_path.write_text(json.dumps(config, indent=2))
    faults = scaled_lhs(int(config["n_faults"]), int(seed))
    done = {(r["fault"], r["method"]) for r in load_runs(out)}
    todo = [{"fault": j, "method": m, "k_true": faults[j].tolist(), "budget": float(budget),
             "run_seed": int(seed) * 100003 + j, "map_path": map_path,
             "options": options or {}, "reference": reference,
             "sensor_noise": float(sensor_noise), "local_observation": local_observation,
             "local_budget": int(local_budget), "params_path": config["params_path"]}
            for j in range(int(n_faults)) for m in methods if (j, m) not in done]
    if max_runs is not None:
        todo = todo[: max(0, int(max_runs))]
    w = default_workers() if workers is None else int(workers)
    runs_path = str(out / RUNS_FILE)
    if resolve_scheduler(scheduler) is None:  # local workers append their own lines
        for item in todo:
            item["runs_path"] = runs_path
            item["progress"] = bool(progress)
        map_ordered(_run_and_record, todo, workers=w)
    else:  # remote workers may not share this disk: record here, as each run arrives
        def record(_i: int, rec: dict[str, Any]) -> None:
            _append_line(runs_path, rec, bool(progress))

        map_ordered(_run_one, todo, scheduler=scheduler, on_result=record)
    return load_runs(out)


def _run_and_record(item: dict[str, Any]) -> dict[str, Any]:
    """Run one diagnosis and append its JSON line at once (see :func:`_append_line`)."""
    rec = _run_one(item)
    _append_line(item["runs_path"], rec, bool(item.get("progress")))
    return rec


def _append_line(runs_path: str, rec: dict[str, Any], progress: bool) -> None:
    """Append one run as a JSON line with one ``write`` on an O_APPEND file, so concurrent
    writers never interleave lines and an interruption loses only the runs still running."""
    line = (json.dumps(json_safe(rec)) + "\n").encode()
    fd = os.open(runs_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)
    finally:
        os.close(fd)
    if progress:
        print(f"campaign: fault {rec['fault']} {rec['method']}: delta={rec['delta']} "
              f"wall={rec['wall_s']:.1f}s", flush=True)


def as_float(v: Any) -> float:
    """A JSON run field as a float (null → NaN, "inf" → inf)."""
    if v is None:
        return np.nan
    if isinstance(v, str):
        return float(v)
    return float(v)
