"""The unit's zero of the fault laws read with its model discrepancy white and correlated.

``mfdi calibrate`` reads the zero point (``mfdi_core.bags.calibration.measure_zero_point``)
with the discrepancy correlated along the manoeuvre. This benchmark reads it both ways from a
calibrated unit's files (its side-car's healthy baseline, as ``mfdi diagnose --params`` loads
it), on the healthy manoeuvres it was calibrated on, with the calibration's fixed costs, and
prints friction and backlash zero ± sd per treatment (JSON, also written to ``--out``).

    python benchmarks/zero_point_treatments.py --bench DIR --unit UNIT.yaml [--out FILE]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "bench_seeded" / \
    "zero_point_treatments.json"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True)
    ap.add_argument("--unit", required=True)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    from mfdi_core.bags.calibration import ZERO_POINT_COSTS
    from mfdi_core.bags.diagnosis import make_diagnoser
    from mfdi_core.bags.intake import observe
    from mfdi_core.bags.manoeuvres import bag_manoeuvres
    from mfdi_core.fdi import in_process_local_stage, local_observation
    from mfdi_core.fdi.discrepancy import ModelDiscrepancy
    from mfdi_core.fdi.unit import load_unit
    from mfdi_core.fdi.zero_point import FaultZeroPoint

    unit = load_unit(args.unit)
    mans = bag_manoeuvres(Path(args.bench) / "healthy_unit").complete
    obs = local_observation("full", unit.encoding_map)
    out: dict = {"unit": args.unit, "manoeuvres": [m.manoeuvre_id for m in mans]}
    for name, correlated in (("white", False), ("correlated", True)):
        disc = ModelDiscrepancy.from_baseline(unit.baseline, correlated=correlated)
        stage = in_process_local_stage(obs, params=unit.params, sensor_sd=unit.sensor_sd,
                                       discrepancy=disc)
        diag = make_diagnoser(unit.encoding_map, costs=ZERO_POINT_COSTS, local_stage=stage,
                              params=unit.params)
        res = diag.diagnose(np.array([observe(unit.encoding_map, m) for m in mans]),
                            np.array([observe(obs, m) for m in mans]))
        out[name] = FaultZeroPoint.from_estimate(res.k, res.k_std,
                                                 unit.params.friction_gain).to_dict()
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
