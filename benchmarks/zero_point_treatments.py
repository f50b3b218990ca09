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

OUT = Path(__file__).resolve().parent / "results" / "bench_seeded" / \
    "zero_point_treatments.json"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True)
    ap.add_argument("--unit", required=True)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    from mfdi_core.bags.calibration import measure_zero_point
    from mfdi_core.bags.manoeuvres import bag_manoeuvres
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(args.unit)
    mans = bag_manoeuvres(Path(args.bench) / "healthy_unit").complete
    out: dict = {"unit": args.unit, "manoeuvres": [m.manoeuvre_id for m in mans]}
    for name, correlated in (("white", False), ("correlated", True)):
        out[name] = measure_zero_point(mans, unit.params, unit.sensor_sd, unit.baseline,
                                       unit.encoding_map, correlated=correlated).to_dict()
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
