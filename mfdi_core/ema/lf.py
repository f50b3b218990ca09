"""Low-fidelity "monitor" EMA model driver (``docs/models.md`` §4; ``kernels.lf_kernel``).

Time step [A, docs/models.md §6]: ``dt_lf = 10 µs`` by default: the ideal sign-function current
control chatters by ≈ Vdc·dt/L_eq = 0.54 A peak to peak at the nominal L_eq = 5 mH, comparable
to the HF band, and the box average over each 0.5 ms output sample removes most of it. A step
is rejected (``ValueError``) above :func:`max_dt`, where the chattering would reach half the
current limit and the current loop no longer regulates.
"""
from __future__ import annotations

import numpy as np

from mfdi_core.ema import kernels
from mfdi_core.ema.faults import FaultedPhysics
from mfdi_core.ema.hf import min_series_inductance, param_vector
from mfdi_core.ema.params import EMAParameters


def max_dt(params: EMAParameters, phys: FaultedPhysics) -> float:
    """LF stability limit dt ≤ Imax · L_eq,min / (2 Vdc) [s] (≈ 111 µs nominal)."""
    return params.i_max * min_series_inductance(phys) / (2.0 * params.vdc)


def run(phys: FaultedPhysics, params: EMAParameters, cmd: np.ndarray, dt: float, sps: int,
        n_out: int, init: np.ndarray | None = None, diagnostics: bool = True
        ) -> dict[str, np.ndarray | None]:
    """Integrate the LF model; outputs box-averaged over ``sps`` steps per output sample.

    ``init`` and ``diagnostics`` as for :func:`mfdi_core.ema.hf.run`; the single-phase LF model
    reads only θm0.
    """
    th0 = 0.0 if init is None else float(init[0])
    i_mon, c, pos, tm, diag = kernels.lf_kernel(
        param_vector(params), phys.as_vector(), cmd, float(dt), int(sps), int(n_out), th0,
        bool(diagnostics))
    return {"current": i_mon, "phase_currents": None, "position_command": c, "position": pos,
            "motor_torque": tm, "diag": diag}
