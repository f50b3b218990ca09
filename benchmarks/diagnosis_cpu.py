"""CPU seconds of a default ``mfdi diagnose --bag`` per manoeuvre, everything in one process.

    .venv/bin/python benchmarks/diagnosis_cpu.py [--bags friction_backlash,short_circuit_b]
        [--out benchmarks/results/diagnosis_cpu.json]

On a shared machine the wall time of a diagnosis says how busy the machine was; its CPU time
does not (to first order). Each manoeuvre is diagnosed by
:func:`mfdi_core.bags.diagnosis.diagnose_bag` with the CLI's defaults, except that the local
stage's runs stay in this process (``workers=1``: lock-step groups of ``LANES`` runs, no pool),
so that ``time.process_time()`` counts every run. Recorded per manoeuvre: its CPU seconds, the
wall time, the diagnosis's own ``elapsed_s`` and ``model_cost_s``, the HF runs of the local
stage and the load average. The wall time on two idle cores is then about the global stage's
CPU plus half the local stage's (its batches spread over two workers).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mfdi_core.bags.diagnosis import diagnose_bag, make_diagnoser  # noqa: E402


def one_process_diagnoser(*args, local_stage=None, **kwargs):
    """The CLI's Diagnoser with the local stage's model in this process."""
    if local_stage is not None:
        local_stage.model.workers = 1
    return make_diagnoser(*args, local_stage=local_stage, **kwargs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bags", default="friction_backlash,short_circuit_b")
    p.add_argument("--out", type=Path, default=REPO / "benchmarks/results/diagnosis_cpu.json")
    args = p.parse_args(argv)
    rows = []
    for name in args.bags.split(","):
        load0, c0, t0 = os.getloadavg(), time.process_time(), time.perf_counter()
        diag = diagnose_bag(REPO / "bags" / name, diagnoser_factory=one_process_diagnoser)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        for r in diag.results:
            rows.append({"bag": name, "manoeuvre_id": r["manoeuvre_id"],
                         "cpu_s": cpu / len(diag.results), "wall_s": wall / len(diag.results),
                         "elapsed_s": r["elapsed_s"], "model_cost_s": r["model_cost_s"],
                         "local_evaluations": r.get("local_evaluations"),
                         "evaluations": r.get("evaluations"), "load_before": list(load0),
                         "load_after": list(os.getloadavg())})
        print(json.dumps(rows[-1]), flush=True)
        args.out.write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows},
                                       indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
