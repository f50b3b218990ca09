"""Bench workflow on the seeded-fault runs: calibrate on the healthy unit only, diagnose each run.

The validation set of the bench workflow is a directory of seeded-fault bags of one unit with
the implanted fault vectors in ``truth.json`` (``{bag: {manoeuvre_id: [k1..k7]}}``) beside a
bag of healthy manoeuvres of the same unit. This benchmark does what a user does, through the
command line only (so it measures the shipped defaults and survives internal moves); stages
(``--stages``, default all, in this order):

1. ``mfdi calibrate --bag HEALTHY --design config/units/bench_unit_design.yaml --out
   DIR/<label>_unit/unit.yaml`` (skipped when the unit exists, or with ``--unit``);
2. ``truth``: the **truth adequacy** of every seeded manoeuvre, χ²/n per channel at the
   implanted k*,

       χ²/n (c) = mean_j (y_c,j − μ̂_c,j)² / (s_c,j² (1 + 1/R) + σ_s,c² [+ σ_δ,c²]),

   μ̂, s² the mean and variance of R HF runs (``mfdi_core.ema.simulate``) in fresh switching
   realisations with the unit's parameters, σ_s,c the unit's sensor noise (its calibration
   side-car, else 0.02 A): with the parameters only, with the healthy baseline subtracted (its
   variance added), with the model discrepancy as a white σ_δ,c² and with it correlated
   along the manoeuvre, χ²/n (c) = r_cᵀ (diag(s_c² (1 + 1/R) + σ_s,c²) + Toeplitz(γ_c))⁻¹ r_c / n
   (``mfdi_core.fdi.discrepancy.ModelDiscrepancy``, the default of ``diagnose --params``); k*
   is the unit's, so with a zero point in the side-car the runs are at its model k
   (``FaultZeroPoint.model_k``);
3. ``single``, ``fused``: ``mfdi diagnose --bag B --params unit.yaml --json`` for every seeded
   bag (CLI defaults), and for a bag of several manoeuvres also ``--fuse`` (one health state);
4. ``holdout``: calibrate on healthy manoeuvres 1–3 (``--ids``), diagnose 4–6: adequacy and
   the upper 95 % bounds of friction, backlash and the short circuits;
5. ``refuse``: ``mfdi calibrate`` on every seeded bag and on ``bags/friction_backlash`` must
   exit non-zero and write nothing.

Per diagnosis: e(k_i) = |k̃_i − k_i*| / k_i* · 100 where k_i* > 0.02 (the paper's eq. 22),
|error|/sd, coverage of the reported 95 % intervals (k7 an arc), χ²/ν in all and per channel,
wall time. Medians over the single runs, and for the fused sets the ratio of each fault's fused
sd to the median single-manoeuvre sd of the same set.

The JSON (``DIR/<label>.json``) is rewritten after every step; a rerun skips what is there, so
an interrupted run resumes; two processes with other ``--label``s and ``--stages`` (and the
same ``--unit``) can share the work.

    python benchmarks/bench_seeded.py --bench DIR [--label defaults] [--stages truth,single]
        [--unit UNIT.yaml] [--diagnose-arg=--no-baseline] [--calibrate-arg=--candidates=...]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "bench_seeded"
NAMES = ("friction", "backlash", "short_a", "short_b", "short_c", "eccentricity", "ecc_phase")
E_K_FLOOR = 0.02
PHASE = 6
CHANNELS = ("current", "phase_a", "phase_b", "phase_c")
GROUPS = {"friction": [0], "backlash": [1], "short_circuits": [2, 3, 4], "eccentricity": [5]}


def _cli(args: list[str], log: Path) -> tuple[int, str, float]:
    """Run ``mfdi ARGS`` (this checkout) → (exit code, stdout, wall seconds); stderr to log."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    with log.open("a", encoding="utf-8") as err:
        err.write(f"$ mfdi {' '.join(args)}\n")
        err.flush()
        p = subprocess.run([sys.executable, "-m", "mfdi_core.cli", *args], cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, stderr=err, text=True, check=False)
    return p.returncode, p.stdout, time.perf_counter() - t0


def diagnosis_metrics(res: dict, k_true: np.ndarray) -> dict:
    """e(k_i), |error|/sd, coverage, χ²/ν of one diagnosis result against the truth."""
    k = np.asarray(res["k"], float)
    d = k - k_true
    d[PHASE] = np.mod(d[PHASE] + 0.5, 1.0) - 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(k_true > E_K_FLOOR, np.abs(d) / k_true * 100.0, np.nan)
    out = {"k": k.round(4).tolist(), "k_true": k_true.round(4).tolist(),
           "e_k": [None if not np.isfinite(v) else round(float(v), 2) for v in e]}
    sd, lo, hi = res.get("k_std"), res.get("k_low"), res.get("k_high")
    if sd is not None and lo is not None and hi is not None:
        sd, lo, hi = (np.asarray(v, float) for v in (sd, lo, hi))
        cov = (k_true >= lo - 1e-12) & (k_true <= hi + 1e-12)
        cov[PHASE] = np.mod(k_true[PHASE] - lo[PHASE], 1.0) <= hi[PHASE] - lo[PHASE] + 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.abs(d) / sd
        out.update({"k_std": sd.round(5).tolist(), "error_over_sd": z.round(3).tolist(),
                    "covered": cov.tolist(), "k_low": lo.round(5).tolist(),
                    "k_high": hi.round(5).tolist()})
    a = res.get("adequacy") or {}
    out["chi2_ratio"] = a.get("chi2_ratio")
    for key in ("channels", "per_channel", "chi2_ratio_channels"):
        if isinstance(a.get(key), dict):
            out["chi2_ratio_channels"] = a[key]
    out["elapsed_s"] = res.get("elapsed_s")
    return out


def _sim(item: tuple) -> np.ndarray:
    from mfdi_core.ema import simulate

    k, params, r = item
    s = simulate(k, "hf", "default", params=params, realisation=int(r))
    return np.column_stack([s.current, s.phase_currents])


def _correlated_chi2(r: np.ndarray, var: np.ndarray, acov: list) -> np.ndarray:
    """χ²/n per channel of residuals ``r`` (n, c) under diag(var) + Toeplitz(γ_c)."""
    from scipy import linalg

    from mfdi_core.fdi.correlated_noise import toeplitz_block

    out = []
    for c in range(r.shape[1]):
        S = np.diag(var[:, c]) + toeplitz_block(acov[c], r.shape[0])
        out.append(float(r[:, c] @ linalg.cho_solve(linalg.cho_factor(S), r[:, c])) / len(r))
    return np.array(out)


def truth_adequacy(unit: Path, recordings: list, runs: int, workers: int,
                   max_lags: tuple[int, ...] = ()) -> dict:
    """χ²/n per channel at the implanted k of each recording (module doc, step 2); for each
    of ``max_lags`` also with the autocovariance truncated at that lag instead of the cutoff
    rule (``with_correlated_lag<L>``: the sensitivity to the rule)."""
    from mfdi_core.ema.params import EMAParameters
    from mfdi_core.parallel import map_ordered

    params = EMAParameters.from_yaml(unit)
    side = unit.with_name(unit.stem + ".calibration.json")
    doc = json.loads(side.read_text()) if side.exists() else {}
    sd = (doc.get("noise") or {}).get("sensor_sd") or {}
    sens = np.array([sd.get("current", 0.02)] + [sd.get("phase", 0.02)] * 3)
    base = doc.get("baseline") if (doc.get("baseline") or {}).get("applied") else None
    disc, acov, fixed = None, None, {}
    if base is not None:
        from mfdi_core.fdi.baseline import HealthyBaseline
        from mfdi_core.fdi.discrepancy import ModelDiscrepancy

        md = ModelDiscrepancy.from_baseline(HealthyBaseline.from_dict(base), correlated=True)
        disc = np.array([md.variance[c] for c in CHANNELS])
        acov = [np.asarray(md.autocovariance[c], float) for c in CHANNELS]
        from mfdi_core.fdi.correlated_noise import discrepancy_autocovariance

        hb = HealthyBaseline.from_dict(base)
        fixed = {L: [discrepancy_autocovariance(hb.discrepancy[c], hb.variance[
            "current" if c == "current" else "phase"], max_lag=L) for c in CHANNELS]
            for L in max_lags}
    zero = None
    if doc.get("zero_point"):
        from mfdi_core.fdi.zero_point import FaultZeroPoint

        zero = FaultZeroPoint.from_dict(doc["zero_point"])
    out = {}
    for key, k, y in recordings:
        if zero is not None:     # the unit's k*, run where the model has it
            k = zero.model_k(k)
        S = np.array(map_ordered(_sim, [(k, params, 700_000 + i) for i in range(runs)],
                                 workers=workers))
        var = S.var(axis=0, ddof=1) * (1 + 1 / runs) + sens ** 2
        entry = {"params": dict(zip(CHANNELS, ((y - S.mean(0)) ** 2 / var).mean(0).round(3)
                                    .tolist(), strict=True))}
        if base is not None:
            dlt = np.column_stack([np.asarray(base["discrepancy"][c], float) for c in CHANNELS])
            bv = np.array([base["variance"]["current"]] + [base["variance"]["phase"]] * 3)
            chi = ((y - dlt - S.mean(0)) ** 2 / (var + bv)).mean(0)
            entry["with_baseline"] = dict(zip(CHANNELS, chi.round(3).tolist(), strict=True))
        if disc is not None:
            chi = ((y - S.mean(0)) ** 2 / (var + disc)).mean(0)
            entry["with_discrepancy"] = dict(zip(CHANNELS, chi.round(3).tolist(), strict=True))
        if acov is not None:
            chi = _correlated_chi2(y - S.mean(0), var, acov)
            entry["with_correlated"] = dict(zip(CHANNELS, chi.round(3).tolist(), strict=True))
            for L, g in fixed.items():
                chi = _correlated_chi2(y - S.mean(0), var, g)
                entry[f"with_correlated_lag{L}"] = dict(zip(CHANNELS, chi.round(3).tolist(),
                                                            strict=True))
        out[key] = entry
    return out


def _median(vals: list) -> float | None:
    v = [float(x) for x in vals if x is not None and np.isfinite(float(x))]
    return float(np.median(v)) if v else None


def summarise(doc: dict) -> dict:
    """Medians over the single-manoeuvre diagnoses; fused sd over median single sd per set."""
    singles = [v for key, v in doc["diagnoses"].items() if not key.endswith(":fused")
               and "k" in v]
    s: dict = {"n_single": len(singles)}
    for g, idx in GROUPS.items():
        s[f"median_e_{g}"] = _median([r["e_k"][i] for r in singles for i in idx])
    s["median_chi2_ratio"] = _median([r.get("chi2_ratio") for r in singles])
    s["median_sd_k1_k5"] = _median([r["k_std"][i] for r in singles if "k_std" in r
                                    for i in range(5)])
    s["median_error_over_sd"] = _median([r["error_over_sd"][i] for r in singles
                                         if "error_over_sd" in r for i in range(6)])
    cov = [c for r in singles if "covered" in r for c in r["covered"][:6]]
    s["coverage_k1_k6"] = float(np.mean(cov)) if cov else None
    s["median_wall_s"] = _median([r.get("wall_s") for r in singles])
    ta = doc.get("truth_adequacy", {})
    kinds = sorted({kk for v in doc.get("truth_adequacy", {}).values() for kk in v})
    for kind in kinds:
        rows = [v[kind] for key, v in ta.items() if kind in v and not key.startswith("healthy")]
        healthy = [v[kind] for key, v in ta.items() if kind in v and key.startswith("healthy")]
        for c in ("current", "phase_a", "phase_b"):
            if rows:
                s[f"truth_{kind}_median_{c}"] = _median([r[c] for r in rows])
            if healthy:
                s[f"truth_{kind}_healthy_median_{c}"] = _median([r[c] for r in healthy])
    chans = [r["chi2_ratio_channels"] for r in singles if "chi2_ratio_channels" in r]
    for c in ("current", "phase_a", "phase_b"):
        s[f"median_chi2_ratio_{c}"] = _median([r[c]["chi2_ratio"] for r in chans if c in r])
    for key, v in doc["diagnoses"].items():
        if not key.endswith(":fused") or "k_std" not in v:
            continue
        bag = key.split(":")[0]
        single = [r for kk, r in doc["diagnoses"].items() if kk.startswith(bag + ":")
                  and not kk.endswith(":fused") and "k_std" in r]
        if single:
            med = np.median([r["k_std"] for r in single], axis=0)
            s[f"{bag}_fused_sd_over_single"] = (np.asarray(v["k_std"]) / med).round(3).tolist()
            zero = _zero_point(doc)
            if zero is not None:   # the fits' own sd, the unit zero's share taken out
                fit = [_fit_sd(r, zero) for r in single]
                s[f"{bag}_fused_fit_sd_over_single"] = (
                    _fit_sd(v, zero) / np.median(fit, axis=0)).round(3).tolist()
    return s


def _zero_point(doc: dict) -> object:
    """The zero of the fault laws in the side-car of the run's unit, or None."""
    side = Path(doc.get("unit") or "").with_suffix(".calibration.json")
    entry = json.loads(side.read_text()).get("zero_point") if side.is_file() else None
    if not entry:
        return None
    from mfdi_core.fdi.zero_point import FaultZeroPoint

    return FaultZeroPoint.from_dict(entry)


def _fit_sd(r: dict, zero: object) -> np.ndarray:
    """A diagnosis's sd before its zero point's share (``FaultZeroPoint.unit_sd`` inverted:
    friction sd_unit² = (sd/d)² + ((1 + a k1)/d² s1)², d = 1 + a z1; backlash sd_unit² = sd² +
    s2²; the model's k1 from the unit's)."""
    sd = np.array(r["k_std"], float)
    a, z1 = zero.friction_gain, zero.zero["friction"]
    d, k1 = 1.0 + a * z1, zero.model_k(r["k"])[0]
    sd[0] = d * np.sqrt(max(sd[0] ** 2 - ((1 + a * k1) / d ** 2 * zero.sd["friction"]) ** 2, 0))
    sd[1] = np.sqrt(max(sd[1] ** 2 - zero.sd["backlash"] ** 2, 0.0))
    return sd


def _save(path: Path, doc: dict) -> None:
    doc["summary"] = summarise(doc)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    tmp.replace(path)


def _load_bags(bench: Path) -> tuple[dict, dict]:
    from mfdi_core.bags.commands import bag_manoeuvres

    truth = json.loads((bench / "seeded_faults" / "truth.json").read_text())
    mans = {bag: bag_manoeuvres(bench / "seeded_faults" / bag).complete for bag in sorted(truth)}
    return truth, mans


def _diagnose_one(doc: dict, path: Path, key: str, cli: list[str], truth: dict, bag: str,
                  fused: bool, log: Path) -> None:
    """One ``mfdi diagnose`` call (its results under ``bag:id`` or ``bag:fused``)."""
    code, out, wall = _cli(cli, log)
    try:
        results = json.loads(out)["results"]
    except (json.JSONDecodeError, KeyError):
        doc["diagnoses"][key] = {"exit": code, "error": "no JSON (see log)"}
        _save(path, doc)
        return
    for res in results:
        mid = res["manoeuvre_id"]
        name = f"{bag}:fused" if fused else f"{bag}:{mid}"
        entry = diagnosis_metrics(res, np.asarray(truth[bag][str(mid)], float))
        entry.update({"exit": code, "wall_s": round(wall / len(results), 2)})
        doc["diagnoses"][name] = entry
    _save(path, doc)
    print(f"{key}: {json.dumps(doc['summary'])}", file=sys.stderr, flush=True)


def _diagnose(doc: dict, path: Path, unit: Path, bench: Path, truth: dict, mans: dict,
              extra: list[str], log: Path, stages: set[str]) -> None:
    """Stages ``single`` (the one-manoeuvre bags, then each manoeuvre of the sets) and
    ``fused`` (each set of several manoeuvres, ``--fuse``)."""
    singles = [b for b in sorted(truth) if len(mans[b]) == 1]
    sets = [b for b in sorted(truth) if len(mans[b]) > 1]
    todo = []
    if "single" in stages:
        todo += [(f"{b}:{m.manoeuvre_id}", b, False) for b in singles for m in mans[b]]
    if "fused" in stages:
        todo += [(f"{b}:fused", b, True) for b in sets]
    if "single" in stages:   # one call diagnoses every manoeuvre of a set
        todo += [(f"{b}:{mans[b][0].manoeuvre_id}", b, False) for b in sets]
    for key, bag, fused in todo:
        if key in doc["diagnoses"]:
            continue
        cli = ["diagnose", "--bag", str(bench / "seeded_faults" / bag), "--params", str(unit),
               "--json", *(["--fuse"] if fused else []), *extra]
        _diagnose_one(doc, path, key, cli, truth, bag, fused, log)


def _refusals(doc: dict, path: Path, bench: Path, truth: dict, workers: int, extra: list[str],
              log: Path) -> None:
    """Stage ``refuse``: ``mfdi calibrate`` on each faulted recording must say no."""
    import tempfile

    bags = [str(ROOT / "bags" / "friction_backlash")] + [
        str(bench / "seeded_faults" / b) for b in sorted(truth)]
    res = doc.setdefault("calibrate_refusals", {})
    for bag in bags:
        name = Path(bag).name
        if name in res:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "x.yaml"
            t0 = time.perf_counter()
            start = len(log.read_text(encoding="utf-8").splitlines()) if log.exists() else 0
            code, stdout, _ = _cli(["calibrate", "--bag", bag, "--out", str(out), "--workers",
                                    str(workers), *extra], log)
            written = sorted(p.name for p in Path(tmp).iterdir())
        tail = log.read_text(encoding="utf-8").splitlines()[start:]   # this call's stderr
        res[name] = {"exit": code, "written": written, "wall_s": round(
            time.perf_counter() - t0, 1), "why": [ln.strip() for ln in tail
                                                  if ln.strip().startswith("- ")],
                     "fit": next((ln.strip() for ln in (stdout.splitlines() + tail)
                                  if ln.startswith("calibrated ")), "")}
        doc["summary_refusals"] = {"all_refused": all(
            v["exit"] != 0 and not v["written"] for v in res.values()), "n": len(res)}
        _save(path, doc)
        print(f"refuse {name}: exit {code}, written {written}", file=sys.stderr, flush=True)


def _holdout(doc: dict, path: Path, bench: Path, out_dir: Path, label: str, workers: int,
             extra_cal: list[str], extra_diag: list[str], log: Path) -> None:
    """Stage ``holdout``: calibrate on healthy manoeuvres 1-3, diagnose 4-6."""
    unit = out_dir / f"{label}_holdout_unit" / "unit.yaml"
    healthy = str(bench / "healthy_unit")
    h = doc.setdefault("holdout", {})
    if not unit.exists():
        code, _, wall = _cli(["calibrate", "--bag", healthy, "--ids", "1,2,3", "--out",
                              str(unit), "--workers", str(workers), *extra_cal], log)
        h["calibration"] = {"exit": code, "wall_s": round(wall, 1)}
        _save(path, doc)
        if code != 0 or not unit.exists():
            return
    if "results" in h:
        return
    code, out, wall = _cli(["diagnose", "--bag", healthy, "--ids", "4,5,6", "--params",
                            str(unit), "--json", *extra_diag], log)
    try:
        results = json.loads(out)["results"]
    except (json.JSONDecodeError, KeyError):
        h["results"] = {"exit": code, "error": "no JSON (see log)"}
        _save(path, doc)
        return
    rows = {}
    for res in results:
        m = diagnosis_metrics(res, np.zeros(7))
        hi = res.get("k_high") or [None] * 7
        a = res.get("adequacy") or {}
        m.update({"k_high": hi, "p_value": a.get("p_value"),
                  "upper_below_0.1": all(v is not None and v < 0.1 for v in hi[:5])})
        rows[str(res["manoeuvre_id"])] = m
    h["results"] = rows
    h["wall_s"] = round(wall, 1)
    _save(path, doc)


def _fmt(v: object, pct: bool = False) -> str:
    if v is None:
        return "–"
    return f"{float(v):.1f} %" if pct else f"{float(v):.3g}"


def table(doc: dict) -> str:
    """The per-run table of a results document (markdown), for docs/bench.md."""
    lines = ["| run | k* (k1..k6) | k̃ | e(k) where k* > 0.02 | sd k1..k5 | covered k1..k6 | "
             "χ²/ν (I / A / B) | wall |", "|---|---|---|---|---|---|---|---|"]
    for key, r in doc.get("diagnoses", {}).items():
        if "k" not in r:
            lines.append(f"| {key} | – | error: {r.get('error')} | | | | | |")
            continue
        e = ", ".join("–" if v is None else f"{v:.0f}" for v in r["e_k"][:6])
        ch = r.get("chi2_ratio_channels") or {}
        per = " / ".join(_fmt((ch.get(c) or {}).get("chi2_ratio"))
                         for c in ("current", "phase_a", "phase_b"))
        cov = "".join("✓" if c else "✗" for c in r.get("covered", [])[:6])
        sd = ", ".join(f"{v:.3f}" for v in r.get("k_std", [])[:5])
        lines.append(f"| {key} | {', '.join(f'{v:.2f}' for v in r['k_true'][:6])} | "
                     f"{', '.join(f'{v:.2f}' for v in r['k'][:6])} | {e} | {sd} | {cov} | "
                     f"{_fmt(r.get('chi2_ratio'))} ({per}) | {_fmt(r.get('wall_s'))} s |")
    return "\n".join(lines)


STAGES = ("truth", "single", "fused", "holdout", "refuse")
DESIGN = "config/units/bench_unit_design.yaml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True, help="directory holding healthy_unit/ and "
                    "seeded_faults/ (with truth.json)")
    ap.add_argument("--out-dir", default=str(OUT))
    ap.add_argument("--label", default="defaults", help="results file stem")
    ap.add_argument("--unit", default=None, help="use this unit YAML instead of calibrating")
    ap.add_argument("--design", default=DESIGN, help=f"the unit's design ({DESIGN})")
    ap.add_argument("--calibrate-arg", action="append", default=[])
    ap.add_argument("--diagnose-arg", action="append", default=[])
    ap.add_argument("--truth-runs", type=int, default=16)
    ap.add_argument("--truth-max-lags", default="",
                    help="comma-separated lags: the truth adequacy also with the discrepancy's "
                    "autocovariance truncated there (sensitivity to the cutoff rule)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--stages", default=",".join(STAGES),
                    help=f"comma-separated, of {','.join(STAGES)} (default all)")
    ap.add_argument("--table", action="store_true",
                    help="print the per-run table of the results file and stop")
    args = ap.parse_args()
    if args.table:
        print(table(json.loads((Path(args.out_dir) / f"{args.label}.json").read_text())))
        return 0
    stages = {x.strip() for x in args.stages.split(",") if x.strip()}
    if stages - set(STAGES):
        ap.error(f"unknown stages {sorted(stages - set(STAGES))}")
    bench, out_dir = Path(args.bench), Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path, log = out_dir / f"{args.label}.json", out_dir / f"{args.label}.log"
    cal_args = ["--design", str(ROOT / args.design), *args.calibrate_arg]
    doc = json.loads(path.read_text()) if path.exists() else {
        "bench": str(bench), "label": args.label, "calibrate_args": cal_args,
        "diagnose_args": args.diagnose_arg, "diagnoses": {}}
    unit = Path(args.unit) if args.unit else out_dir / f"{args.label}_unit" / "unit.yaml"
    if stages & {"truth", "single", "fused"} and not unit.exists():
        code, _, wall = _cli(["calibrate", "--bag", str(bench / "healthy_unit"), "--out",
                              str(unit), "--workers", str(args.workers), *cal_args], log)
        doc["calibration"] = {"exit": code, "wall_s": round(wall, 1)}
        if code != 0 or not unit.exists():
            _save(path, doc)
            print(f"calibration failed (exit {code}); see {log}", file=sys.stderr)
            return 2
    doc["unit"] = str(unit)
    truth, mans = _load_bags(bench)
    if "truth" in stages and "truth_adequacy" not in doc:
        from mfdi_core.bags.commands import bag_manoeuvres

        recs = [(f"{bag}:{m.manoeuvre_id}", np.asarray(truth[bag][str(m.manoeuvre_id)], float),
                 np.column_stack([m.equivalent_current, m.phase_currents]))
                for bag in sorted(truth) for m in mans[bag]]
        recs += [(f"healthy:{m.manoeuvre_id}", np.zeros(7),
                  np.column_stack([m.equivalent_current, m.phase_currents]))
                 for m in bag_manoeuvres(bench / "healthy_unit").complete]
        lags = tuple(int(x) for x in args.truth_max_lags.split(",") if x.strip())
        doc["truth_adequacy"] = truth_adequacy(unit, recs, args.truth_runs, args.workers, lags)
        _save(path, doc)
    _diagnose(doc, path, unit, bench, truth, mans, args.diagnose_arg, log, stages)
    if "holdout" in stages:
        _holdout(doc, path, bench, out_dir, args.label, args.workers, cal_args,
                 args.diagnose_arg, log)
    if "refuse" in stages:
        _refusals(doc, path, bench, truth, args.workers, cal_args, log)
    _save(path, doc)
    print(json.dumps(doc["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
