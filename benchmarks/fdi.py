"""Full numerical identification campaign (paper §V, Fig. 5 analogue); prints JSON.

    .venv/bin/python benchmarks/fdi.py [--faults 50] [--budget 30] [--workers 2]
        [--methods ego,ego+local,mfei+local,least-squares] [--reference independent|same]
        [--sensor-noise 0.02] [--local-observation full|current|map] [--local-budget 800]
        [--charge-decisions] [--out benchmarks/results/fdi_independent]
        [--max-runs N]

Default protocol: independent references (another switching realisation plus 0.02 A sensor
noise, docs/identifiability.md §4), accuracy as |error|, e(k_i) (k_i* > 0.02), |error|/CRLB
(the bound of the signal each method uses) and 95 % interval coverage. ``--reference same
--out benchmarks/results/fdi`` is the paper's protocol (the model's own realisation).

Resumable: rerun the same command and the finished runs in OUT/runs.jsonl are kept (stop it any
time; ``--max-runs`` limits the new runs of one invocation so that "as many faults as fit" can
be run in slices). Writes OUT/summary.json, OUT/table.md and OUT/fig_campaign.png and prints the
summary (per method: median and IQR of e(k_i) per parameter and of δ*, median wall time, HF/LF
evaluations, speed-ups versus EGO in wall clock and HF-equivalent cost).

    .venv/bin/python benchmarks/fdi.py --projection [--out benchmarks/results/fdi]
        [--overhead benchmarks/results/overhead.json] [--hf-s 60] [--diagnosis DIAG.json ...]

computes, without running anything, the **paper-regime projection** (:func:`paper_projection`)
from the recorded evaluations of OUT/runs.jsonl and the measured loop overhead, writes
OUT/projection.json and prints it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mfdi_core.fdi.campaign import run_campaign  # noqa: E402
from mfdi_core.fdi.campaign_report import format_table, plot_campaign  # noqa: E402

#: The paper's HF model runs ≈ 100× slower than real time: 60 s per 0.6 s manoeuvre.
PAPER_HF_S = 60.0


def paper_projection(out_dir: str, overhead_path: str, hf_s: float = PAPER_HF_S) -> dict:
    """PROJECTION (not a measurement) of each method's wall time in the paper's cost regime.

    For every recorded run of ``out_dir/runs.jsonl`` (global stage)::

        T = n_HF · t_HF + n_LF · r · t_HF + Σ_iterations o_method(N_i)

    with t_HF = ``hf_s`` (the paper's HF model: ≈ 100× slower than real time), r = the run's
    measured LF/HF cost ratio (``costs`` of the run), and o_method(N) the per-iteration loop
    overhead measured by ``benchmarks/overhead.py`` (``per_iteration_<method>_s``, linear in N
    between the measured N, constant outside), summed over the run's iterations with
    N_i = N_final − iterations + i. Also projected: the time to reach EGO's final discrepancy
    of the same fault (from the trace's HF-equivalent cost at that point, ×t_HF, plus the
    overhead of the iterations spent so far), and for ``+local`` methods the local stage's HF
    runs × t_HF, reported separately. The evaluation counts are those recorded with the loop
    of the run's code; a faster loop does not change them (it picks from the same
    acquisition), but the projection assumes the same counts.
    """
    import numpy as np

    with open(os.path.join(out_dir, "runs.jsonl")) as fh:
        runs = [json.loads(line) for line in fh if line.strip()]
    with open(overhead_path) as fh:
        ov = json.load(fh)
    rows = sorted(ov["overhead_vs_n"], key=lambda r: r["n"])
    ns = np.array([r["n"] for r in rows], float)

    def per_iter(method: str, n: np.ndarray) -> np.ndarray:
        base = method.split("+")[0]
        key = f"per_iteration_{base}_s"
        return np.interp(n, ns, np.array([r[key] for r in rows], float))

    def reach(trace: list, level: float) -> float:
        for row in trace:
            if row[2] <= level * (1 + 1e-9) + 1e-12:
                return float(row[1])
        return float("inf")

    ego = {r["fault"]: r for r in runs if r["method"] == "ego"}
    out: dict = {"label": "PROJECTION - not a measurement", "hf_s": hf_s,
                 "source_runs": os.path.join(out_dir, "runs.jsonl"),
                 "overhead_json": overhead_path,
                 "overhead_commit": ov.get("commit"), "methods": {}}
    for method in dict.fromkeys(r["method"] for r in runs):
        rs = [r for r in runs if r["method"] == method and r.get("evaluations")]
        tot, model, loop, to_ego, local, ratio = [], [], [], [], [], []
        for r in rs:
            ev = r["evaluations"]
            n_hf, n_lf = float(ev[-1]), float(ev[0]) if len(ev) > 1 else 0.0
            costs = r.get("costs") or [None, None]
            rr = (float(costs[0]) / float(costs[-1]) if len(ev) > 1 and costs[0] and costs[-1]
                  else 0.0)
            it = int(r.get("iterations") or 0)
            n_final = n_hf + n_lf
            o = per_iter(method, n_final - it + np.arange(1, it + 1)) if it else np.zeros(0)
            t_model = (n_hf + n_lf * rr) * hf_s
            tot.append(t_model + float(np.sum(o)))
            model.append(t_model)
            loop.append(float(np.sum(o)))
            ratio.append(rr)
            spent = float(r.get("spent") or 0.0)
            if r["fault"] in ego and ego[r["fault"]]["delta"] is not None:
                c = reach(r.get("trace") or [], float(ego[r["fault"]]["delta"]))
                if np.isfinite(c) and spent > 0:
                    to_ego.append(c * hf_s + float(np.sum(o)) * min(1.0, c / spent))
                else:
                    to_ego.append(float("inf"))
            local.append(float(r.get("local_evaluations") or 0) * hf_s)
        stats = {"runs": len(rs), "lf_hf_cost_ratio_median": float(np.median(ratio)),
                 "projected_global_s_median": float(np.median(tot)),
                 "projected_model_s_median": float(np.median(model)),
                 "projected_loop_overhead_s_median": float(np.median(loop)),
                 "projected_to_ego_final_delta_s_median":
                     float(np.median(to_ego)) if to_ego else None,
                 "reached_ego_final_delta": int(np.sum(np.isfinite(to_ego))) if to_ego else None,
                 "projected_local_stage_s_median": float(np.median(local))}
        out["methods"][method] = stats
    e = out["methods"].get("ego")
    if e:
        for st in out["methods"].values():
            st["speedup_vs_ego_global"] = (e["projected_global_s_median"]
                                           / st["projected_global_s_median"])
            if st["projected_to_ego_final_delta_s_median"]:
                # ratio of medians: EGO's time to its own final δ / the method's time to it
                st["speedup_vs_ego_to_ego_final_delta"] = (
                    e["projected_to_ego_final_delta_s_median"]
                    / st["projected_to_ego_final_delta_s_median"])
    return out


def diagnosis_projection(diag_json: str, overhead_path: str, hf_s: float = PAPER_HF_S) -> list:
    """The same PROJECTION for the results of ``mfdi diagnose --bag ... --json`` (one per
    manoeuvre): global stage n_HF t_HF + n_LF r t_HF + loop overhead, local stage HF runs t_HF."""
    import numpy as np

    with open(diag_json) as fh:
        d = json.load(fh)
    with open(overhead_path) as fh:
        rows = sorted(json.load(fh)["overhead_vs_n"], key=lambda r: r["n"])
    ns = np.array([r["n"] for r in rows], float)
    out = []
    for r in d.get("results", []):
        n_lf, n_hf = (float(r["evaluations"][0]), float(r["evaluations"][-1]))
        ratio = float(r["costs"][0]) / float(r["costs"][-1])
        it = int(r["iterations"])
        key = f"per_iteration_{r['method']}_s"
        o = np.interp(n_lf + n_hf - it + np.arange(1, it + 1), ns,
                      np.array([x[key] for x in rows], float))
        glob = (n_hf + n_lf * ratio) * hf_s
        out.append({"label": "PROJECTION - not a measurement", "source": diag_json,
                    "manoeuvre_id": r.get("manoeuvre_id"), "method": r["method"],
                    "measured_elapsed_s": r.get("elapsed_s"),
                    "measured_model_cost_s": r.get("model_cost_s"),
                    "evaluations": r["evaluations"], "iterations": it,
                    "local_evaluations": r.get("local_evaluations"),
                    "lf_hf_cost_ratio": ratio, "projected_global_model_s": glob,
                    "projected_global_loop_overhead_s": float(np.sum(o)),
                    "projected_global_s": glob + float(np.sum(o)),
                    "projected_local_stage_s": float(r.get("local_evaluations") or 0) * hf_s})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", type=int, default=50)
    ap.add_argument("--budget", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--methods", default="ego,ego+local,mfei+local,least-squares")
    ap.add_argument("--reference", choices=("independent", "same"), default="independent")
    ap.add_argument("--sensor-noise", type=float, default=0.02)
    ap.add_argument("--local-observation", choices=("full", "current", "map"), default="full")
    ap.add_argument("--local-budget", type=int, default=800)
    ap.add_argument("--max-runs", type=int, default=None)
    ap.add_argument("--charge-decisions", action="store_true",
                    help="measured costs include the loop's decision time (MFBO "
                    "charge_decisions)")
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "fdi_independent"))
    ap.add_argument("--projection", action="store_true",
                    help="only compute the paper-regime projection of OUT (no runs)")
    ap.add_argument("--overhead", default=os.path.join("benchmarks", "results", "overhead.json"))
    ap.add_argument("--hf-s", type=float, default=PAPER_HF_S)
    ap.add_argument("--diagnosis", nargs="*", default=[],
                    help="with --projection: also project these `mfdi diagnose --json` outputs")
    args = ap.parse_args()
    if args.projection:
        proj = paper_projection(args.out, args.overhead, args.hf_s)
        proj["diagnoses"] = [p for f in args.diagnosis
                             for p in diagnosis_projection(f, args.overhead, args.hf_s)]
        proj["command"] = " ".join(["benchmarks/fdi.py", *sys.argv[1:]])
        with open(os.path.join(args.out, "projection.json"), "w") as fh:
            fh.write(json.dumps(proj, indent=2) + "\n")
        print(json.dumps(proj, indent=2))
        return 0
    t0 = time.perf_counter()
    run_campaign(args.out, n_faults=args.faults, methods=args.methods.split(","),
                 seed=args.seed, budget=args.budget, workers=args.workers,
                 max_runs=args.max_runs, progress=True, reference=args.reference,
                 sensor_noise=args.sensor_noise, local_observation=args.local_observation,
                 local_budget=args.local_budget,
                 options={"charge_decisions": True} if args.charge_decisions else None)
    summary = plot_campaign(args.out)
    summary["command"] = " ".join(sys.argv)
    summary["this_invocation_s"] = time.perf_counter() - t0
    summary["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count()}
    print(format_table(summary), file=sys.stderr)
    print(json.dumps(summary, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
