"""Benchmark of the EMA models: prints (and with ``--against`` writes) one JSON object.

    .venv/bin/python benchmarks/models.py [--repeats 7] [--batch 32] [--workers 2]
    .venv/bin/python benchmarks/models.py --against REV [--rounds 9] [--out FILE]

Without ``--against``: figures for the default manoeuvre (0.6 s simulated): HF and LF wall time
per simulation (median of ``repeats`` after compilation / cache load), real-time factor
(simulated time / wall time), LF-to-HF cost ratio, the first-call time in this process (numba
cache load, or compilation when the cache is cold), and batch throughput of ``simulate_batch``
on ``workers`` processes versus one (pool start-up included).

With ``--against REV``: today's tree and revision REV (checked out by ``git worktree add`` into
a temporary directory) are timed in the same run, each in its own worker process that imports
its own ``mfdi_core``; the measurements alternate between the two trees round by round (the
order flips every round) so that a change of the machine's load hits both alike, and the
figures are medians over the rounds. Per tree: ns per 1 µs step of one ``simulate`` (HF,
defaults; today's tree also without diagnostics), ns per run-step of ``simulate_batch`` on one
worker over 16 runs of different k and realisations, and HF runs per second per core (CPU
time of the worker, which is what a busy shared machine does not distort; wall figures are
kept as well). The deterministic run (k = 0, realisation 0) of both trees is compared (RMS
and max |ΔI|). JSON in ``benchmarks/results/models_against_<REV>.json`` by default.
"""
from __future__ import annotations

import argparse
import inspect
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if "--worker" not in sys.argv:
    sys.path.insert(0, str(ROOT))

#: HF throughput targets against the revision before the kernel rewrite.
TARGET_BATCH_SPEEDUP = 6.0
TARGET_SCALAR_SPEEDUP = 2.0
TARGET_DETERMINISTIC_RMS_A = 1e-6
#: Runs of one batch measurement (different k and realisations).
BATCH_RUNS = 16


# ------------------------------------------------------------------------------------------
# single-tree figures (no --against)
# ------------------------------------------------------------------------------------------
def _median_wall(fidelity: str, repeats: int) -> tuple[float, float]:
    from mfdi_core.ema import simulate
    k = np.zeros(7)
    t0 = time.perf_counter()
    simulate(k, fidelity=fidelity)
    first = time.perf_counter() - t0
    walls = [simulate(k, fidelity=fidelity).wall_time_s for _ in range(repeats)]
    return statistics.median(walls), first


def _machine() -> dict:
    return {"cpus_available": len(os.sched_getaffinity(0)),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "python": platform.python_version(), "processor": platform.machine()}


def single_tree(args: argparse.Namespace) -> dict:
    """The figures of today's tree alone (the benchmark's original output)."""
    from mfdi_core.ema import MODEL_VERSION, get_manoeuvre, simulate_batch
    from mfdi_core.sampling import scaled_lhs
    man = get_manoeuvre("default")
    hf_wall, hf_first = _median_wall("hf", args.repeats)
    lf_wall, lf_first = _median_wall("lf", args.repeats)
    K = scaled_lhs(args.batch, seed=0)
    batch = {}
    for workers in sorted({1, args.workers}):
        t0 = time.perf_counter()
        simulate_batch(K[:2], fidelity="hf", workers=workers)      # pool start-up + 2 runs
        small = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = simulate_batch(K, fidelity="hf", workers=workers)
        wall = time.perf_counter() - t0
        assert len(res) == args.batch
        batch[str(workers)] = {"wall_s": round(wall, 3),
                               "hf_sims_per_s": round(args.batch / wall, 2),
                               "startup_plus_2_runs_s": round(small, 3)}
    return {
        "model_version": MODEL_VERSION,
        "manoeuvre": man.key,
        "simulated_s": man.duration_s,
        "hf": {"dt_s": 1e-6, "wall_s_median": round(hf_wall, 4),
               "real_time_factor": round(man.duration_s / hf_wall, 1),
               "first_call_s": round(hf_first, 3)},
        "lf": {"dt_s": 1e-5, "wall_s_median": round(lf_wall, 5),
               "real_time_factor": round(man.duration_s / lf_wall, 1),
               "first_call_s": round(lf_first, 3)},
        "lf_to_hf_cost_ratio": round(hf_wall / lf_wall, 1),
        "batch_hf": {"n": args.batch, "by_workers": batch,
                     "speedup": round(batch["1"]["wall_s"]
                                      / batch[str(args.workers)]["wall_s"], 2),
                     "note": "the local pool starts once (forkserver + import + numba cache "
                             "load, in startup_plus_2_runs_s) and is reused"},
        "targets": {"hf_real_time_factor_ge_10": man.duration_s / hf_wall >= 10.0,
                    "lf_cost_ratio_ge_10": hf_wall / lf_wall >= 10.0},
        "machine": _machine(),
        "repeats": args.repeats,
    }


# ------------------------------------------------------------------------------------------
# worker process: one tree's mfdi_core, commands as JSON lines on stdin
# ------------------------------------------------------------------------------------------
def _timed(fn: object, *args: object, **kw: object) -> tuple[object, float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args, **kw)  # type: ignore[operator]
    return out, time.perf_counter() - w0, time.process_time() - c0


def _answer(cmd: dict, lean_ok: bool) -> dict:
    """One worker command → its answer (timings in s of wall and of process CPU time)."""
    import mfdi_core
    from mfdi_core.ema import MODEL_VERSION, simulate, simulate_batch
    op = cmd["op"]
    if op == "info":
        return {"mfdi_core": mfdi_core.__file__, "model_version": MODEL_VERSION,
                "lean": lean_ok}
    if op == "scalar":
        kw = {"diagnostics": False} if cmd.get("lean") and lean_ok else {}
        _, wall, cpu = _timed(simulate, np.array(cmd["k"]), realisation=cmd["r"], **kw)
        return {"wall_s": wall, "cpu_s": cpu}
    if op == "batch":
        res, wall, cpu = _timed(simulate_batch, np.array(cmd["K"]), workers=1,
                                realisations=cmd["reals"])
        return {"wall_s": wall, "cpu_s": cpu, "n": len(res)}  # type: ignore[arg-type]
    if op == "signals":
        res = simulate(np.array(cmd["k"]), realisation=cmd["r"])
        return {"current": res.current.tolist(), "phases": res.phase_currents.tolist()}
    return {"error": f"unknown op {op!r}"}


def worker() -> int:
    """Serve timing commands for the ``mfdi_core`` on PYTHONPATH (one JSON line per answer)."""
    from mfdi_core.ema import simulate
    lean_ok = "diagnostics" in inspect.signature(simulate).parameters
    for line in sys.stdin:
        cmd = json.loads(line)
        if cmd["op"] == "quit":
            break
        print(json.dumps(_answer(cmd, lean_ok)), flush=True)
    return 0


class Tree:
    """A worker process running one tree's ``mfdi_core``."""

    def __init__(self, name: str, root: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(root))
        self.name = name
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     env=env, cwd=str(root))

    def ask(self, **cmd: object) -> dict:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker of {self.name} exited (code {self.proc.poll()})")
        return json.loads(line)

    def close(self) -> None:
        try:
            self.ask(op="quit")
        except (RuntimeError, BrokenPipeError, json.JSONDecodeError):
            pass
        self.proc.wait(timeout=30)


# ------------------------------------------------------------------------------------------
# comparison (--against)
# ------------------------------------------------------------------------------------------
def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout.strip()


def _runs() -> tuple[np.ndarray, list[int]]:
    from mfdi_core.sampling import scaled_lhs
    return scaled_lhs(BATCH_RUNS, seed=11), list(range(1, BATCH_RUNS + 1))


def _round(trees: list[Tree], K: np.ndarray, reals: list[int], rnd: int,
           lean: bool) -> dict:
    """One measurement of each kind on each tree, the order of the trees flipping by round."""
    order = trees if rnd % 2 == 0 else trees[::-1]
    j = rnd % len(reals)
    out: dict = {t.name: {} for t in trees}
    for tree in order:
        out[tree.name]["scalar"] = tree.ask(op="scalar", k=K[j].tolist(), r=reals[j])
        if lean and tree.name == "today":
            out[tree.name]["scalar_lean"] = tree.ask(op="scalar", k=K[j].tolist(), r=reals[j],
                                                     lean=True)
    for tree in order:
        out[tree.name]["batch"] = tree.ask(op="batch", K=K.tolist(), reals=reals)
    out["load_1min"] = os.getloadavg()[0]
    return out


def _summary(rounds: list[dict], name: str, steps: int) -> dict:
    def med(kind: str, key: str) -> float:
        return statistics.median(r[name][kind][key] for r in rounds)

    out = {"scalar_ns_per_step_cpu": med("scalar", "cpu_s") / steps * 1e9,
           "scalar_ns_per_step_wall": med("scalar", "wall_s") / steps * 1e9,
           "batch_ns_per_run_step_cpu": med("batch", "cpu_s") / (BATCH_RUNS * steps) * 1e9,
           "batch_ns_per_run_step_wall": med("batch", "wall_s") / (BATCH_RUNS * steps) * 1e9,
           "batch_runs_per_s_per_core": BATCH_RUNS / med("batch", "cpu_s"),
           "batch_runs_per_s_wall": BATCH_RUNS / med("batch", "wall_s"),
           "scalar_runs_per_s_per_core": 1.0 / med("scalar", "cpu_s")}
    if "scalar_lean" in rounds[0][name]:
        out["scalar_lean_ns_per_step_cpu"] = med("scalar_lean", "cpu_s") / steps * 1e9
    return {k: round(v, 3) for k, v in out.items()}


def _ratio(rounds: list[dict], kind: str, key: str, new_kind: str | None = None) -> float:
    """Median over rounds of previous / today (paired within each round)."""
    return round(statistics.median(r["previous"][kind][key] / r["today"][new_kind or kind][key]
                                   for r in rounds), 3)


def against(args: argparse.Namespace) -> dict:
    """Time today's tree and revision ``args.against`` interleaved; return the JSON object."""
    from mfdi_core.ema import get_manoeuvre
    rev = _git("rev-parse", "--verify", f"{args.against}^{{commit}}")
    steps = int(round(get_manoeuvre("default").duration_s / 1e-6))
    K, reals = _runs()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="mfdi_against_") as tmp:
        wt = Path(tmp) / "tree"
        _git("worktree", "add", "--detach", str(wt), rev)
        trees = [Tree("today", ROOT), Tree("previous", wt)]
        try:
            info = {t.name: t.ask(op="info") for t in trees}
            for t in trees:                          # compile / load the caches, warm up
                t.ask(op="scalar", k=K[0].tolist(), r=reals[0])
                t.ask(op="batch", K=K[:4].tolist(), reals=reals[:4])
            sig = {t.name: t.ask(op="signals", k=[0.0] * 7, r=0) for t in trees}
            rounds = [_round(trees, K, reals, i, info["today"]["lean"])
                      for i in range(args.rounds)]
        finally:
            for t in trees:
                t.close()
            _git("worktree", "remove", "--force", str(wt))
    d_i = np.array(sig["today"]["current"]) - np.array(sig["previous"]["current"])
    d_ph = np.array(sig["today"]["phases"]) - np.array(sig["previous"]["phases"])
    ratios = {"batch_runs_per_core": _ratio(rounds, "batch", "cpu_s"),
              "batch_runs_wall": _ratio(rounds, "batch", "wall_s"),
              "scalar_simulate": _ratio(rounds, "scalar", "cpu_s"),
              "scalar_simulate_wall": _ratio(rounds, "scalar", "wall_s")}
    if info["today"]["lean"]:
        ratios["scalar_simulate_no_diagnostics"] = _ratio(rounds, "scalar", "cpu_s",
                                                          "scalar_lean")
    det_rms = float(np.sqrt(np.mean(d_i * d_i)))
    loads = [r["load_1min"] for r in rounds]
    return {
        "against": {"rev": args.against, "commit": rev}, "today": _git("rev-parse", "HEAD"),
        "dirty": bool(_git("status", "--porcelain", "--untracked-files=no", "--", ".",
                           ":!benchmarks/results")),
        "trees": info, "manoeuvre": "default@1", "steps_per_run": steps,
        "batch_runs": BATCH_RUNS, "rounds": args.rounds,
        "today_figures": _summary(rounds, "today", steps),
        "previous_figures": _summary(rounds, "previous", steps),
        "speedup_today_over_previous": ratios,
        "deterministic_run": {"rms_delta_current_a": det_rms,
                              "max_abs_delta_current_a": float(np.max(np.abs(d_i))),
                              "max_abs_delta_phase_a": float(np.max(np.abs(d_ph)))},
        "targets": {
            f"batch_ge_{TARGET_BATCH_SPEEDUP:g}x": ratios["batch_runs_per_core"]
            >= TARGET_BATCH_SPEEDUP,
            f"simulate_ge_{TARGET_SCALAR_SPEEDUP:g}x": ratios["scalar_simulate"]
            >= TARGET_SCALAR_SPEEDUP,
            f"simulate_without_diagnostics_ge_{TARGET_SCALAR_SPEEDUP:g}x":
                ratios.get("scalar_simulate_no_diagnostics", 0.0) >= TARGET_SCALAR_SPEEDUP,
            "deterministic_rms_le_1e-6_a": det_rms <= TARGET_DETERMINISTIC_RMS_A},
        "load_average": {"before_1_5_15": [round(x, 2) for x in load_before],
                         "during_1min_min_median_max": [round(min(loads), 2),
                                                        round(statistics.median(loads), 2),
                                                        round(max(loads), 2)]},
        "machine": _machine(),
        "raw_rounds": rounds,
        "note": "figures are medians over rounds; ratios are medians of per-round paired "
                "ratios previous/today; *_cpu and per_core use each worker's CPU time",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--against", metavar="REV", help="git revision to time against")
    ap.add_argument("--rounds", type=int, default=9, help="interleaved rounds (--against)")
    ap.add_argument("--out", type=Path, help="JSON file (--against; default in "
                    "benchmarks/results/)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker()
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    if args.against is None:
        print(json.dumps(single_tree(args), indent=2))
        return 0
    out = against(args)
    path = args.out or ROOT / "benchmarks" / "results" / f"models_against_{args.against}.json"
    path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    shown = {k: v for k, v in out.items() if k != "raw_rounds"}
    print(json.dumps(shown, indent=2))
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
