"""The report of an identification campaign: per-method summary, Markdown table, figures.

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
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.fdi.campaign import RUNS_FILE, as_float, json_safe, load_runs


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
        e = np.array([[as_float(x) for x in r["e_k"]] if r["e_k"] else [np.nan] * len(names)
                      for r in rs])
        delta = np.array([as_float(r["delta"]) for r in rs])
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
            "model_s_median": float(np.nanmedian([as_float(r["model_s"]) for r in rs])),
            "hf_evals_median": float(np.median(ev[:, -1])),
            "lf_evals_median": float(np.median(ev[:, 0])) if ev.shape[1] > 1 else 0.0,
            "spent_median": float(np.median([r["spent"] for r in rs])),
        }
        stats.update(_accuracy(rs, names))
        if ego:
            sp_w, sp_c, reached = [], [], 0
            for f, r in by[m].items():
                if f not in ego or ego[f]["delta"] is None:
                    continue
                target = as_float(ego[f]["delta"])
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


def _column(rs: list[dict[str, Any]], key: str, n: int) -> np.ndarray:
    """(runs, n) array of a per-fault list field; missing → NaN, booleans → 0/1."""
    rows = []
    for r in rs:
        v = r.get(key)
        rows.append([np.nan] * n if v is None else [as_float(x) for x in v])
    return np.array(rows, dtype=float).reshape(len(rs), n)


def _accuracy(rs: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """Medians of |error| and |error|/CRLB, 95 % coverage (k1–k6 pooled and per fault)."""
    n = len(names)
    err = _column(rs, "abs_error", n)
    ratio = _column(rs, "error_over_crlb", n)
    white = _column(rs, "error_over_crlb_white", n)
    cov = _column(rs, "covered", n)
    chi = np.array([as_float((r.get("adequacy") or {}).get("chi2_ratio")) for r in rs])
    with np.errstate(all="ignore"):
        def med(a: np.ndarray) -> list[float | None]:
            return [None if not np.any(np.isfinite(c)) else float(np.nanmedian(c))
                    for c in a.T]
        out: dict[str, Any] = {
            "abs_error_median": dict(zip(names, med(err), strict=True)),
            "error_over_crlb_median": dict(zip(names, med(ratio), strict=True)),
            "error_over_crlb_white_median": dict(zip(names, med(white), strict=True)),
            "coverage": dict(zip(names, [None if not np.any(np.isfinite(c))
                                         else float(np.nanmean(c)) for c in cov.T],
                                 strict=True)),
            "chi2_ratio_median": None if not np.any(np.isfinite(chi))
            else float(np.nanmedian(chi)),
        }
        c6 = cov[:, :6]
        out["coverage_k1_k6"] = None if not np.any(np.isfinite(c6)) else float(np.nanmean(c6))
    return out


def _curve(runs: list[dict[str, Any]], grid: np.ndarray, col: int) -> np.ndarray:
    """Best-so-far metric (trace column) of each run on a common time grid (NaN before)."""
    vals = np.full((len(runs), len(grid)), np.nan)
    for i, r in enumerate(runs):
        tr = np.array([[as_float(x) for x in row] for row in r["trace"]]) if r["trace"] else None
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
    if any(r.get("error_over_crlb") for r in runs):
        plot_estimates(runs, out / "fig_estimates.png")
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2))
    (out / "table.md").write_text(format_table(summary))
    return summary


def plot_estimates(runs: list[dict[str, Any]], path: str | os.PathLike) -> None:
    """The final estimates against the bound: per fault component, the empirical distribution
    over faults of |error| / CRLB for each method (the target 2 dashed), and in the last panel
    the share of k1–k6 components whose 95 % interval covers the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = next(r["names"] for r in runs if r.get("names"))
    methods = list(dict.fromkeys(r["method"] for r in runs))
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    for i, (ax, name) in enumerate(zip(axes.ravel(), names, strict=False)):
        for m in methods:
            v = np.sort([as_float(r["error_over_crlb"][i]) for r in runs if r["method"] == m
                         and r.get("error_over_crlb")])
            v = v[np.isfinite(v)]
            if v.size:
                ax.step(np.maximum(v, 1e-2), np.arange(1, v.size + 1) / v.size, where="post",
                        label=m)
        ax.axvline(2.0, color="k", ls="--", lw=0.8)
        ax.set_xscale("log")
        ax.set_ylim(0, 1)
        ax.set_title(f"{name}: |error| / bound")
        ax.set_ylabel("share of faults ≤ x")
    ax = axes.ravel()[-1]
    cov = [np.mean([bool(c) for r in runs if r["method"] == m and r.get("covered")
                    for c in r["covered"][:6] if c is not None] or [np.nan]) for m in methods]
    ax.barh(range(len(methods)), 100 * np.asarray(cov, float))
    ax.axvline(90, color="k", ls="--", lw=0.8)
    ax.set_yticks(range(len(methods)), methods)
    ax.set_xlim(0, 100)
    ax.set_title("95 % interval coverage, k1–k6 (%)")
    axes.ravel()[0].legend(fontsize=8)
    n = len({r["fault"] for r in runs})
    fig.suptitle(f"mfdi campaign: final estimates against the bound under the measured noise "
                 f"(references.measured_bound), {n} faults")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
    lines += ["", "| method | " + " | ".join(f"|err|/CRLB {s} med" for s in short)
              + " | 95 % coverage k1–k6 | χ²/ν med | |err|/CRLB per-sample noise model "
              "k1…k6 med |", "|" + "---|" * (len(short) + 4)]
    for m, s in summary["methods"].items():
        r = s.get("error_over_crlb_median") or {}
        w = s.get("error_over_crlb_white_median") or {}
        cells = ["–" if r.get(n) is None else f"{r[n]:.1f}" for n in names]
        c6 = s.get("coverage_k1_k6")
        ch = s.get("chi2_ratio_median")
        lines.append(f"| {m} | " + " | ".join(cells) + " | "
                     + ("–" if c6 is None else f"{100 * c6:.0f} %") + " | "
                     + ("–" if ch is None else f"{ch:.2f}") + " | "
                     + " ".join("–" if w.get(n) is None else f"{w[n]:.1f}" for n in names[:6])
                     + " |")
    return "\n".join(lines) + "\n"
