"""High-fidelity EMA model driver (``docs/models.md`` §3; kernel in ``kernels.hf_kernel``).

Time step [A, docs/models.md §6]: ``dt_hf = 1 µs`` by default. The accuracy rule is that each
excursion across the hysteresis band is resolved in ≥ 10 steps, dt ≤ h L_eq / (10 Vdc) ≈ 1.9 µs
with the nominal set (L_eq = 2 L0 = 5 mH); 1 µs satisfies it with margin. A step is *rejected*
(``ValueError``) when it exceeds the stability limit :func:`max_dt`: one step would move a
phase current by more than the whole band h, so the comparators can no longer regulate.
"""
from __future__ import annotations

import numpy as np

from mfdi_core.ema import kernels, kernels_batch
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


#: Fewest runs worth a batched kernel call: a call costs about as much as two scalar runs
#: whatever its number of runs (the empty lanes repeat a run), so smaller groups run one by one.
MIN_BATCH_RUNS = 3


def run_batch(phys: list[FaultedPhysics], params: EMAParameters, cmd: np.ndarray, dt: float,
              sps: int, n_out: int, inits: np.ndarray, include_hinge: bool = True,
              diagnostics: bool = True) -> list[dict[str, np.ndarray]]:
    """Integrate several HF runs that share ``params``, ``cmd`` and the step, in lock step.

    Run j has faulted physics ``phys[j]`` and initial state ``inits[j]`` (as :func:`run`); the
    runs go through ``kernels_batch.hf_kernel_batch`` ``LANES`` at a time (the last group
    padded with copies of its last run; a group of fewer than :data:`MIN_BATCH_RUNS` runs
    through :func:`run`), and each result equals :func:`run` of that run.
    """
    n = len(phys)
    states = np.asarray(inits, dtype=np.float64).reshape(n, 4)
    pv = param_vector(params)
    lanes = kernels_batch.LANES
    out: list[dict[str, np.ndarray]] = []
    for start in range(0, n, lanes):
        rows = min(lanes, n - start)
        if rows < MIN_BATCH_RUNS:
            out.extend(run(phys[j], params, cmd, dt, sps, n_out, include_hinge, states[j],
                           diagnostics) for j in range(start, start + rows))
            continue
        idx = [start + min(b, rows - 1) for b in range(lanes)]
        fb = np.array([phys[j].as_vector() for j in idx])
        i_mon, ph, c, pos, tm, diag = kernels_batch.hf_kernel_batch(
            pv, fb, cmd, float(dt), int(sps), int(n_out), bool(include_hinge),
            np.ascontiguousarray(states[idx]), bool(diagnostics))
        for b in range(rows):
            out.append({"current": i_mon[:, b].copy(), "phase_currents": ph[:, :, b].copy(),
                        "position_command": c.copy(), "position": pos[:, b].copy(),
                        "motor_torque": tm[:, b].copy(), "diag": diag[:, b].copy()})
    return out
