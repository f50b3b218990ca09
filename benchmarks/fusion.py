"""Evidence from several manoeuvres: friction sd of a fused 4-manoeuvre bag vs one manoeuvre.

    .venv/bin/python benchmarks/fusion.py [--manoeuvres 4] [--out benchmarks/results/fusion.json]

Writes a bag of M manoeuvres of one health state (HF model, each manoeuvre its own switching
realisation, 0.02 A sensor noise, the sample bags' recipe in ``bags/make_samples.py``) to a
temporary directory, then runs ``mfdi diagnose --bag DIR --json`` (each manoeuvre alone) and
``mfdi diagnose --bag DIR --fuse --json`` (one diagnosis of all M). Prints JSON: the single
manoeuvres' and the fused k, k_std, wall time, and the ratio fused / median single sd per
fault (expected ≈ sqrt((1/M + 1/(2M))/(1 + 1/2)) with a 2-run model mean for one manoeuvre and
2M runs for M fused, 0.5 for M = 4, when both fits reach the noise level).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

K_TRUE = [0.3, 0.1, 0.2, 0.05, 0.05, 0.1, 0.5]


def write_bag(path: str, m: int) -> None:
    from mfdi_core.bags.bagfile import write_chunks
    from mfdi_core.bags.stream import chunk_signal
    from mfdi_core.ema import simulate

    chunks = []
    for i in range(m):
        sim = simulate(np.array(K_TRUE), fidelity="hf", manoeuvre="default", noise_std=0.02,
                       seed=7100 + i, realisation=710_000_000 + i)
        chunks += chunk_signal(sim, 50, manoeuvre_id=i + 1,
                               start_ns=1735689600 * 10**9 + i * 2 * 10**9)
    write_chunks(path, chunks, custom_data={"mfdi.true_k": json.dumps(K_TRUE)})


def diagnose(path: str, fuse: bool) -> tuple[dict, float]:
    cmd = [os.path.join(os.path.dirname(sys.executable), "mfdi"), "diagnose", "--bag", path,
           "--json"] + (["--fuse"] if fuse else [])
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(out.stdout), time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--manoeuvres", type=int, default=4)
    ap.add_argument("--out", default=os.path.join("benchmarks", "results", "fusion.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = os.path.join(tmp, "fused")
        write_bag(bag, args.manoeuvres)
        single, t_single = diagnose(bag, False)
        fused, t_fused = diagnose(bag, True)
    sds = np.array([r["k_std"] for r in single["results"]], float)
    f = fused["results"][0]
    ratio = (np.asarray(f["k_std"], float) / np.median(sds, axis=0)).tolist()
    summary = {"k_true": K_TRUE, "manoeuvres": args.manoeuvres,
               "single": [{"k": r["k"], "k_std": r["k_std"],
                           "adequacy": (r.get("adequacy") or {}).get("chi2_ratio")}
                          for r in single["results"]],
               "fused": {"k": f["k"], "k_std": f["k_std"],
                         "adequacy": (f.get("adequacy") or {}).get("chi2_ratio")},
               "sd_ratio_fused_over_single_median": ratio,
               "expected_ratio": float(np.sqrt(1.5 / args.manoeuvres / 1.5)),
               "wall_s": {"single_all": t_single, "fused": t_fused},
               "command": " ".join(sys.argv)}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(summary, fh, indent=2)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
