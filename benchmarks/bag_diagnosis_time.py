"""Time ``mfdi diagnose --bag`` per manoeuvre on the sample bags and the bench unit; JSON.

    .venv/bin/python benchmarks/bag_diagnosis_time.py [--bags nominal,friction_backlash,...]
        [--out benchmarks/results/bag_diagnosis_time.json]

Each bag is one ``mfdi diagnose --bag bags/NAME --json`` process (the CLI's defaults; the bench
unit with ``--params config/units/bench_unit.yaml``), run one after the other. Recorded per
manoeuvre: ``elapsed_s`` and ``model_cost_s`` as the diagnosis reports them; per bag: the
process's wall time, the CPU seconds of the process and its pool workers (``RUSAGE_CHILDREN``
of this script, which waits for them), the load average before and after. The summary: median
and worst ``elapsed_s`` over every manoeuvre. Written after every bag; a rerun keeps the bags
already in ``--out`` (resumable).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SAMPLE_BAGS = ("nominal", "friction_backlash", "short_circuit_b", "eccentricity")
UNIT_BAG = "bench_unit"
UNIT_PARAMS = "config/units/bench_unit.yaml"


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def time_bag(name: str) -> dict:
    """One ``mfdi diagnose --bag`` process on ``bags/<name>``: its manoeuvres' times."""
    cmd = [sys.executable, "-m", "mfdi_core.cli", "diagnose", "--bag", f"bags/{name}", "--json"]
    if name == UNIT_BAG:
        cmd += ["--params", UNIT_PARAMS]
    load0, cpu0, t0 = os.getloadavg(), _children_cpu(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    out = {"bag": name, "command": " ".join(["mfdi"] + cmd[3:]), "exit": proc.returncode,
           "wall_s": wall, "cpu_s": cpu, "load_before": list(load0),
           "load_after": list(os.getloadavg())}
    try:
        res = json.loads(proc.stdout)
    except json.JSONDecodeError:
        out["error"] = proc.stderr[-2000:]
        return out
    out["manoeuvres"] = [{"manoeuvre_id": r["manoeuvre_id"], "elapsed_s": r["elapsed_s"],
                          "model_cost_s": r["model_cost_s"],
                          "local_evaluations": r.get("local_evaluations"),
                          "k": r["k"]} for r in res.get("results", [])]
    out["rejected"] = res.get("rejected", [])
    return out


def summary(bags: list[dict]) -> dict:
    """Median and worst seconds per manoeuvre over every bag."""
    t = [m["elapsed_s"] for b in bags for m in b.get("manoeuvres", [])]
    if not t:
        return {}
    return {"manoeuvres": len(t), "median_s": float(np.median(t)), "worst_s": float(max(t)),
            "targets": {"median_le_10_s": bool(np.median(t) <= 10.0),
                        "worst_le_20_s": bool(max(t) <= 20.0)}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bags", default=",".join(SAMPLE_BAGS + (UNIT_BAG,)))
    p.add_argument("--out", type=Path, default=REPO / "benchmarks/results/bag_diagnosis_time.json")
    args = p.parse_args(argv)
    done: dict = json.loads(args.out.read_text()) if args.out.exists() else {"bags": []}
    have = {b["bag"] for b in done["bags"] if "manoeuvres" in b}
    done["bags"] = [b for b in done["bags"] if b["bag"] in have]
    for name in [b for b in args.bags.split(",") if b and b not in have]:
        done["bags"].append(time_bag(name))
        done["summary"] = summary(done["bags"])
        done["machine"] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(done, indent=1) + "\n")
        b = done["bags"][-1]
        print(f"{name}: {[round(m['elapsed_s'], 1) for m in b.get('manoeuvres', [])]} s, "
              f"load {b['load_before'][0]:.1f}->{b['load_after'][0]:.1f}", flush=True)
    print(json.dumps(done.get("summary", {}), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
