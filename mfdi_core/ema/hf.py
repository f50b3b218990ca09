"""High-fidelity EMA model driver (``docs/models.md`` §3; kernel in ``kernels.hf_kernel``).

Time step [A, docs/models.md §6]: ``dt_hf = 1 µs`` by default. The accuracy rule is that each
excursion across the hysteresis band is resolved in ≥ 10 steps, dt ≤ h L_eq / (10 Vdc) ≈ 1.9 µs
with the nominal set (L_eq = 2 L0 = 5 mH); 1 µs satisfies it with margin. A step is *rejected*
(``ValueError``) when it exceeds the stability limit :func:`max_dt`: one step would move a
phase current by more than the whole band h, so the comparators can no longer regulate.
"""
from __future__ import annotations

import numpy as np

from mfdi_core.ema import kernels
from mfdi_core.ema.faults import FaultedPhysics
from mfdi_core.ema.params import EMAParameters


def min_series_inductance(phys: FaultedPhysics) -> float:
    """Smallest inductance of two phases in series, min over pairs (L_p + L_q) [H]."""
    lj = np.asarray(phys.ind, dtype=np.float64)
    return float(min(lj[0] + lj[1], lj[1] + lj[2], lj[0] + lj[2]))


def max_dt(params: EMAParameters, phys: FaultedPhysics) -> float:
    """HF stability limit dt ≤ h · L_eq,min / Vdc [s] (≈ 18.5 µs nominal, 4.6 µs at k3=k4=1)."""
    return params.hyst_band * min_series_inductance(phys) / params.vdc


def param_vector(params: EMAParameters) -> np.ndarray:
    """Parameters in the order the kernels read (``kernels.P_FIELDS``)."""
    return np.array([float(getattr(params, n)) for n in kernels.P_FIELDS], dtype=np.float64)


def run(phys: FaultedPhysics, params: EMAParameters, cmd: np.ndarray, dt: float, sps: int,
        n_out: int, include_hinge: bool = True, init: np.ndarray | None = None,
        diagnostics: bool = True) -> dict[str, np.ndarray]:
    """Integrate the HF model; outputs box-averaged over ``sps`` steps per output sample.

    ``init`` = (θm0, iA0, iB0, iC0), the initial rotor angle and phase currents (zeros: rest).
    ``diagnostics`` = False skips the run-wide diagnostics (``diag`` is then zero but for
    ``n_steps``); the signals are the same either way.
    """
    state = np.zeros(4) if init is None else np.asarray(init, dtype=np.float64)
    i_mon, ph, c, pos, tm, diag = kernels.hf_kernel(
        param_vector(params), phys.as_vector(), cmd, float(dt), int(sps), int(n_out),
        bool(include_hinge), state, bool(diagnostics))
    return {"current": i_mon, "phase_currents": ph, "position_command": c, "position": pos,
            "motor_torque": tm, "diag": diag}

