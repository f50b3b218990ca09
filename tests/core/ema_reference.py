"""Reference outputs of the EMA kernels, pinned before the kernels were rewritten for speed.

The kernels were rewritten (revolution counter, reciprocals, rotated eccentricity, batched
lanes) without changing an equation, so every output must stay equal to the previous kernel's
to rounding. This module names a fixed set of runs, and writes their outputs with whatever
``mfdi_core`` is on the path:

    git worktree add /tmp/ref d70c63e          # the commit before the rewrite
    PYTHONPATH=/tmp/ref python tests/core/ema_reference.py tests/core/data/ema_reference.npz

``tests/core/test_ema_kernels.py`` compares today's kernels with the saved file (1e-9 A).
Saved arrays rather than the old kernel itself: the test needs neither the git history nor a
second compilation of the old kernel, and the file keeps pinning the outputs across later
rewrites (regenerate it, with the reason in the commit, only when the model is meant to change).
"""
from __future__ import annotations

import dataclasses
import sys

import numpy as np

#: (name, fidelity, manoeuvre, k, realisation, parameter overrides)
CASES: tuple[tuple[str, str, str, tuple[float, ...], int, dict[str, float]], ...] = (
    ("hf_nominal", "hf", "default", (0, 0, 0, 0, 0, 0, 0), 0, {}),
    ("hf_mixed_r1", "hf", "default", (0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.3), 1, {}),
    ("hf_ecc_r2", "hf", "default", (0.05, 0.2, 0.0, 0.1, 0.05, 0.3, 0.6), 2, {}),
    ("hf_shorts_r5", "hf", "default", (0.3, 0.0, 0.4, 0.0, 0.0, 0.0, 0.0), 5, {}),
    ("hf_step_r3", "hf", "step", (0.0, 0.5, 0.0, 0.0, 0.2, 0.5, 0.25), 3, {}),
    ("hf_hall_r4", "hf", "default", (0.1, 0.0, 0.0, 0.0, 0.0, 0.3, 0.5), 4,
     {"hall_speed": 1.0, "hall_gain_d": 0.2}),
    ("lf_nominal", "lf", "default", (0, 0, 0, 0, 0, 0, 0), 0, {}),
    ("lf_mixed_r1", "lf", "default", (0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.3), 1, {}),
    ("lf_ecc_r2", "lf", "default", (0.05, 0.2, 0.0, 0.1, 0.05, 0.3, 0.6), 2, {}),
)
#: Output fields saved per case (``phase_currents`` for HF only).
SIGNALS = ("current", "phase_currents", "position", "motor_torque")


def run_case(case: tuple) -> object:
    """Simulate one case with the ``mfdi_core`` on the path; returns the SimulationResult."""
    import inspect

    from mfdi_core.ema import default_parameters, simulate
    _, fid, man, k, real, over = case
    params = dataclasses.replace(default_parameters(), **over)
    # an older tree always computed the diagnostics; today's computes them when asked for
    ask = {"diagnostics": True} if "diagnostics" in inspect.signature(simulate).parameters else {}
    return simulate(np.array(k, dtype=float), fidelity=fid, manoeuvre=man, params=params,
                    realisation=real, **ask)


def main(argv: list[str]) -> int:
    """Write every case's signals and diagnostics to the ``.npz`` named by ``argv[0]``."""
    if len(argv) != 1:
        print(__doc__)
        return 2
    data: dict[str, np.ndarray] = {}
    for case in CASES:
        res = run_case(case)
        for sig in SIGNALS:
            value = getattr(res, sig)
            if value is not None:
                data[f"{case[0]}/{sig}"] = value
        data[f"{case[0]}/diagnostics"] = np.array(list(res.diagnostics.values()))
    np.savez_compressed(argv[0], **data)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
