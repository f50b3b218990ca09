"""Identification campaigns (seed paper §V): every method on every scaled-LHS fault.

``run_campaign(out_dir, n_faults, methods, seed, budget, ...)``:

* faults k*_j = ``scaled_lhs(n_faults, seed)`` (incipient faults, spec ema_models.md §8);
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

:func:`summarize` computes per method the median / IQR of e(k_i) and δ*, wall time, HF/LF
evaluations and the speed-up versus EGO measured in the same campaign:

* ``speedup_wall_median`` = median EGO wall time / median wall time of the method;
* ``speedup_to_ego_accuracy`` (per fault, then median): time EGO needed to first reach its
  final δ*, divided by the time the method needed to reach that same δ* (∞ if never: the
  fraction reached is reported as ``reached_ego_accuracy``); the same ratio on the
  HF-equivalent cost axis is ``speedup_cost_to_ego_accuracy``.
"""
from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.fdi.discrepancy import relative_error
from mfdi_core.parallel import default_workers, map_ordered, resolve_scheduler
from mfdi_core.sampling import scaled_lhs

RUNS_FILE = "runs.jsonl"
CONFIG_FILE = "campaign.json"


def _run_one(item: dict[str, Any]) -> dict[str, Any]:
    from mfdi_core.compression import EncodingMap, load_default_map
    from mfdi_core.fdi import Diagnoser, in_process_models

    emap = load_default_map() if item["map_path"] is None else EncodingMap.load(item["map_path"])
    models = in_process_models(emap)
    k_true = np.asarray(item["k_true"], float)
    reference = models[-1](k_true[None])[0]
    diag = Diagnoser(emap, models, method=item["method"], budget=item["budget"],
                     seed=item["run_seed"], **item["options"])
    res = diag.diagnose(reference)
    trace = []
    best = np.inf
    for h in res.history:
        if h["ok"] and h["fidelity"] == len(models) - 1 and h["delta"] < best:
            best = h["delta"]
            trace.append([h["elapsed_s"], h["spent"], best]
                         + relative_error(k_true, h["k"]).tolist())
    e = None if res.k is None else relative_error(k_true, res.k).tolist()
    return {"fault": item["fault"], "method": item["method"], "k_true": k_true.tolist(),
            "k_est": None if res.k is None else res.k.tolist(), "e_k": e,
            "delta": res.discrepancy, "wall_s": res.elapsed_s, "model_s": res.model_cost_s,
            "evaluations": res.evaluations, "failed": res.failed_evaluations,
            "spent": res.spent, "stop_reason": res.stop_reason, "iterations": res.iterations,
            "costs": res.to_dict()["costs"], "trace": trace, "names": list(res.names),
            "refined_delta": res.refined_discrepancy,
            "refined_e_k": None if res.refined_k is None
            else relative_error(k_true, res.refined_k).tolist()}


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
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
                 progress: bool = False, scheduler: str | None = None) -> list[dict[str, Any]]:
    """Run (or resume) a campaign; return every finished run (see module docstring).

    ``scheduler`` (or ``$MFDI_SCHEDULER``) runs the diagnoses on a Dask cluster; every run has
    its own seed, so results do not depend on where it ran. Runs finished on the cluster are
    appended to ``runs.jsonl`` by this process as they arrive."""
    from mfdi_core.bayes.loop import METHODS

    if n_faults < 1:
        raise ValueError(f"n_faults must be >= 1, got {n_faults}")
    methods = list(methods)
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ValueError(f"unknown method(s) {bad}; choose from {', '.join(METHODS)}")
    if not (np.isfinite(budget) and budget > 0):
        raise ValueError(f"budget must be positive, got {budget}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = {"n_faults": int(n_faults), "methods": methods, "seed": int(seed),
              "budget": float(budget), "map_path": map_path, "options": options or {}}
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
             "options": options or {}}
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
    line = (json.dumps(_json_safe(rec)) + "\n").encode()
    fd = os.open(runs_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)
    finally:
        os.close(fd)
    if progress:
        print(f"campaign: fault {rec['fault']} {rec['method']}: delta={rec['delta']} "
              f"wall={rec['wall_s']:.1f}s", flush=True)


def _num(v: Any) -> float:
    if v is None:
        return np.nan
    if isinstance(v, str):
        return float(v)
    return float(v)


def _reach(trace: list[list[float]], level: float, axis: int) -> float:
    for row in trace:
        if row[2] <= level * (1 + 1e-9) + 1e-12:
            return float(row[axis])
    return np.inf


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-method statistics and speed-ups versus EGO (see module docstring)."""
    methods = list(dict.fromkeys(r["method"] for r in runs))
    names = runs[0]["names"] if runs else []
    by = {m: {r["fault"]: r for r in runs if r["method"] == m} for m in methods}
    out: dict[str, Any] = {"methods": {}, "n_faults": len({r["fault"] for r in runs})}
    ego = by.get("ego", {})
    for m in methods:
        rs = list(by[m].values())
        e = np.array([[_num(x) for x in r["e_k"]] if r["e_k"] else [np.nan] * len(names)
                      for r in rs])
        delta = np.array([_num(r["delta"]) for r in rs])
        wall = np.array([r["wall_s"] for r in rs])
        ev = np.array([r["evaluations"] for r in rs])
        stats: dict[str, Any] = {
            "runs": len(rs),
            "e_k_median": dict(zip(names, np.nanmedian(e, axis=0).tolist(), strict=True)),
            "e_k_q25": dict(zip(names, np.nanpercentile(e, 25, axis=0).tolist(), strict=True)),
            "e_k_q75": dict(zip(names, np.nanpercentile(e, 75, axis=0).tolist(), strict=True)),
            "delta_median": float(np.nanmedian(delta)),
            "delta_q25": float(np.nanpercentile(delta, 25)),
            "delta_q75": float(np.nanpercentile(delta, 75)),
            "wall_s_median": float(np.median(wall)),
            "model_s_median": float(np.median([r["model_s"] for r in rs])),
            "hf_evals_median": float(np.median(ev[:, -1])),
            "lf_evals_median": float(np.median(ev[:, 0])) if ev.shape[1] > 1 else 0.0,
            "spent_median": float(np.median([r["spent"] for r in rs])),
        }
        if ego:
            sp_w, sp_c, reached = [], [], 0
            for f, r in by[m].items():
                if f not in ego or ego[f]["delta"] is None:
                    continue
                target = _num(ego[f]["delta"])
                t_ego = _reach(ego[f]["trace"], target, 0)
                c_ego = _reach(ego[f]["trace"], target, 1)
                t_m = _reach(r["trace"], target, 0)
                c_m = _reach(r["trace"], target, 1)
                reached += int(np.isfinite(t_m))
                sp_w.append(t_ego / t_m if np.isfinite(t_m) and t_m > 0 else 0.0)
                sp_c.append(c_ego / c_m if np.isfinite(c_m) and c_m > 0 else 0.0)
            ego_wall = float(np.median([r["wall_s"] for r in ego.values()]))
            stats["speedup_wall_median"] = ego_wall / stats["wall_s_median"]
            stats["speedup_to_ego_accuracy"] = float(np.median(sp_w)) if sp_w else None
            stats["speedup_cost_to_ego_accuracy"] = float(np.median(sp_c)) if sp_c else None
            stats["reached_ego_accuracy"] = reached / max(1, len(sp_w))
        out["methods"][m] = stats
    out["names"] = names
    return out


def _curve(runs: list[dict[str, Any]], grid: np.ndarray, col: int) -> np.ndarray:
    """Best-so-far metric (trace column) of each run on a common time grid (NaN before)."""
    vals = np.full((len(runs), len(grid)), np.nan)
    for i, r in enumerate(runs):
        tr = np.array([[_num(x) for x in row] for row in r["trace"]]) if r["trace"] else None
        if tr is None:
            continue
        idx = np.searchsorted(tr[:, 0], grid, side="right") - 1
        ok = idx >= 0
        vals[i, ok] = tr[idx[ok], col]
    return vals


def plot_campaign(out_dir: str | os.PathLike) -> dict[str, Any]:
    """Fig. 5 analogue (``fig_campaign.png``) + ``summary.json`` + ``table.md``; returns summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    runs = load_runs(out)
    if not runs:
        raise ValueError(f"no finished runs in {out / RUNS_FILE}")
    summary = summarize(runs)
    names = summary["names"]
    methods = list(summary["methods"])
    t_all = [row[0] for r in runs for row in r["trace"]]
    grid = np.logspace(np.log10(max(min(t_all), 1e-3)), np.log10(max(t_all)), 60)
    panels = [("δ*", 2)] + [(f"e({n}) %", 3 + i) for i, n in enumerate(names)]
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), sharex=True)
    for ax, (title, col) in zip(axes.ravel(), panels, strict=False):
        for m in methods:
            v = _curve([r for r in runs if r["method"] == m], grid, col)
            with np.errstate(all="ignore"):
                ok = np.sum(np.isfinite(v), axis=0) > 0
                med = np.full(len(grid), np.nan)
                lo = med.copy()
                hi = med.copy()
                med[ok] = np.nanmedian(v[:, ok], axis=0)
                lo[ok] = np.nanpercentile(v[:, ok], 25, axis=0)
                hi[ok] = np.nanpercentile(v[:, ok], 75, axis=0)
            ax.plot(grid, med, label=m)
            ax.fill_between(grid, lo, hi, alpha=0.2)
        ax.set_xscale("log")
        ax.set_yscale("log" if col == 2 else "symlog")
        ax.set_title(title)
        ax.set_xlabel("wall time [s]")
    axes.ravel()[0].legend()
    fig.suptitle(f"mfdi campaign: median and 25–75 % band over {summary['n_faults']} faults")
    fig.tight_layout()
    fig.savefig(out / "fig_campaign.png", dpi=110)
    plt.close(fig)
    (out / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2))
    (out / "table.md").write_text(format_table(summary))
    return summary


def format_table(summary: dict[str, Any]) -> str:
    """Markdown table of final medians (and IQR) per method."""
    names = summary["names"]
    short = ["k1", "k2", "k3", "k4", "k5", "k6", "k7"][: len(names)]
    head = ("| method | " + " | ".join(f"e({s}) % med [IQR]" for s in short)
            + " | δ* med [IQR] | wall s | HF evals | LF evals | speed-up wall (medians) "
            "| speed-up to EGO accuracy: wall / HF-eq cost (reached) |")
    lines = [head, "|" + "---|" * (len(short) + 7)]
    for m, s in summary["methods"].items():
        cells = [f"{s['e_k_median'][n]:.1f} [{s['e_k_q25'][n]:.1f}–{s['e_k_q75'][n]:.1f}]"
                 for n in names]
        sp = s.get("speedup_wall_median")
        sa = s.get("speedup_to_ego_accuracy")
        sc = s.get("speedup_cost_to_ego_accuracy")
        re_ = s.get("reached_ego_accuracy")
        lines.append(
            f"| {m} | " + " | ".join(cells)
            + f" | {s['delta_median']:.3f} [{s['delta_q25']:.3f}–{s['delta_q75']:.3f}]"
            + f" | {s['wall_s_median']:.1f} | {s['hf_evals_median']:.0f} | "
            f"{s['lf_evals_median']:.0f} | "
            + ("–" if sp is None else f"{sp:.2f}×") + " | "
            + ("–" if sa is None else f"{sa:.2f}× / {sc:.2f}× ({100 * re_:.0f} %)") + " |")
    return "\n".join(lines) + "\n"
