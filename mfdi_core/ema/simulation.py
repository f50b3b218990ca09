"""One entry point for both fidelities: :func:`simulate` and :func:`simulate_batch`."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.ema import hf, kernels, kernels_batch, lf
from mfdi_core.ema.adc import quantise
from mfdi_core.ema.faults import (
    FaultedPhysics,
    physical_parameters,
    validate_fault_batch,
    validate_fault_vector,
)
from mfdi_core.ema.manoeuvre import Manoeuvre, command_samples, get_manoeuvre
from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash
from mfdi_core.ema.signal import add_sensor_noise
from mfdi_core.parallel import map_ordered

#: Version of the model equations; bump whenever a change alters any simulated output.
MODEL_VERSION = "ema-1"

#: The model fidelities, low to high: the order of the Diagnoser's model list
#: (``in_process_models``), of the diagnosis node's ``costs`` and of ``interfaces.MODEL_SERVICE``.
FIDELITIES: tuple[str, ...] = ("lf", "hf")


@dataclass
class SimulationResult:
    """Outputs of one simulation, every signal box-averaged over the output sample interval.

    ``t`` are the interval centres (``Manoeuvre.time_grid``); ``current`` is the monitored I
    [A] (contract 2); ``phase_currents`` (n, 3) [A] for HF, ``None`` for LF; positions [rad];
    ``motor_torque`` Tm [N·m]. ``diagnostics`` holds run-wide scalars (peak phase current,
    energy terms, …; see ``kernels.DIAG_FIELDS``).
    """

    t: np.ndarray
    current: np.ndarray
    phase_currents: np.ndarray | None
    position_command: np.ndarray
    position: np.ndarray
    motor_torque: np.ndarray
    wall_time_s: float
    fidelity: str
    manoeuvre: str
    k: np.ndarray
    dt: float = 0.0
    params_hash: str = ""
    model_version: str = MODEL_VERSION
    noise_std: float = 0.0
    seed: int | None = None
    diagnostics: dict[str, float] = field(default_factory=dict)
    realisation: int = 0

    def to_npz(self, path: str | Path) -> None:
        """Write every field to a ``.npz`` file (``numpy.load`` reads it back)."""
        data: dict[str, Any] = {
            "t": self.t, "current": self.current, "position_command": self.position_command,
            "position": self.position, "motor_torque": self.motor_torque, "k": self.k,
            "wall_time_s": self.wall_time_s, "fidelity": self.fidelity,
            "manoeuvre": self.manoeuvre, "dt": self.dt, "params_hash": self.params_hash,
            "model_version": self.model_version, "noise_std": self.noise_std,
            "seed": -1 if self.seed is None else self.seed, "realisation": self.realisation,
            "diagnostics_names": np.array(list(self.diagnostics)),
            "diagnostics_values": np.array(list(self.diagnostics.values()), dtype=np.float64),
        }
        if self.phase_currents is not None:
            data["phase_currents"] = self.phase_currents
        np.savez(path, **data)


def _resolve_dt(dt: float | None, fidelity: str, params: EMAParameters, phys: FaultedPhysics,
                man: Manoeuvre) -> tuple[float, int]:
    """Validate the step; return (dt, steps per output sample)."""
    if dt is None:
        dt = params.dt_hf if fidelity == "hf" else params.dt_lf
    try:
        dt = float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"dt must be a number of seconds, got {dt!r}") from exc
    limit = (hf.max_dt if fidelity == "hf" else lf.max_dt)(params, phys)
    limit = min(limit, 0.5 * params.tau_d, man.sample_interval_s)
    if not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt = {dt!r} s: the time step must be finite and in (0, {limit:.3g}] s "
                         f"for fidelity {fidelity!r}")
    if dt > limit:
        raise ValueError(f"dt = {dt!r} s is unstable for fidelity {fidelity!r}: allowed range "
                         f"(0, {limit:.3g}] s (stability limit for these parameters and k)")
    period = params.comparator_period
    if fidelity == "hf" and period > 0.0:
        n_cmp = round(period / dt)
        if n_cmp < 1 or abs(period / dt - n_cmp) > 1e-6 * (period / dt):
            raise ValueError(f"comparator_period = {period!r} s must be a whole multiple of the "
                             f"HF step dt = {dt!r} s")
    ratio = man.sample_interval_s / dt
    sps = int(round(ratio))
    if abs(ratio - sps) > 1e-6 * ratio:
        raise ValueError(f"dt = {dt!r} s must divide the output interval "
                         f"{man.sample_interval_s!r} s of manoeuvre {man.key!r} into an integer "
                         f"number of steps")
    return man.sample_interval_s / sps, sps


#: Realisation jitter [A]: the rotor angle is drawn in ±ROTOR_ANGLE_JITTER rad (mechanical; the
#: Hall sensors resolve π/3 electrical, the LVDT measures the output shaft, so no sensor sees
#: it) and each of iA0, iB0 in ±h/4 (inside the comparators' band h; iC0 = −iA0 − iB0).
ROTOR_ANGLE_JITTER = 1e-4
#: Stream key of the realisation generator (distinct from the sensor-noise seeds).
REALISATION_STREAM = 0x5EED


def realisation_state(realisation: int, params: EMAParameters) -> np.ndarray:
    """Initial state (θm0, iA0, iB0, iC0) of switching realisation ``realisation``.

    ``0`` is the deterministic run (all zeros: rest, no current). ``r ≥ 1`` draws a physically
    negligible state from ``numpy.random.default_rng((REALISATION_STREAM, r))``: the
    hysteresis comparators then switch in a pattern independent of every other realisation
    (``docs/identifiability.md`` §1: σ_sw ≈ 0.066 A per 2 kHz sample of I), while the
    expected signal is unchanged.
    """
    try:
        r = int(realisation)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"realisation must be an integer >= 0, got {realisation!r}") from exc
    if r != realisation or r < 0:
        raise ValueError(f"realisation must be an integer >= 0, got {realisation!r}")
    if r == 0:
        return np.zeros(4)
    rng = np.random.default_rng((REALISATION_STREAM, r))
    th0 = ROTOR_ANGLE_JITTER * rng.uniform(-1.0, 1.0)
    ia, ib = 0.25 * params.hyst_band * rng.uniform(-1.0, 1.0, size=2)
    return np.array([th0, ia, ib, -(ia + ib)])


def _check_fidelity(fidelity: str) -> str:
    if fidelity not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {FIDELITIES}, got {fidelity!r}")
    return fidelity


def _check_params(params: EMAParameters | None) -> EMAParameters:
    params = default_parameters() if params is None else params
    if not isinstance(params, EMAParameters):
        raise ValueError(f"params must be an EMAParameters, got {type(params).__name__}")
    return params


def _result(raw: dict, man: Manoeuvre, fidelity: str, kk: np.ndarray, step: float,
            params: EMAParameters, wall: float, realisation: int, diagnostics: bool,
            noise: float = 0.0, seed: int | None = None) -> SimulationResult:
    """Wrap one run's kernel outputs (``hf.run`` / ``lf.run`` form) into a SimulationResult.

    With ``noise`` > 0 the currents are measured: sensor noise, then the current ADC
    (:func:`mfdi_core.ema.adc.quantise`; none at ``adc_bits`` = 0).
    """
    current, phase = raw["current"], raw["phase_currents"]
    if noise > 0.0:
        rng = np.random.default_rng(seed)
        current = quantise(add_sensor_noise(current, noise, rng), params)
        if phase is not None:
            phase = quantise(add_sensor_noise(phase, noise, rng), params)
    diag = ({name: float(v) for name, v in zip(kernels.DIAG_FIELDS, raw["diag"], strict=True)}
            if diagnostics else {})
    return SimulationResult(
        t=man.time_grid(), current=current, phase_currents=phase,
        position_command=raw["position_command"], position=raw["position"],
        motor_torque=raw["motor_torque"], wall_time_s=wall, fidelity=fidelity,
        manoeuvre=man.key, k=kk, dt=step, params_hash=parameter_hash(params),
        noise_std=noise, seed=seed, diagnostics=diag, realisation=int(realisation))


def simulate(k: object, fidelity: str = "hf", manoeuvre: str | Manoeuvre = "default",
             params: EMAParameters | None = None, dt: float | None = None,
             noise_std: float = 0.0, seed: int | None = None,
             realisation: int = 0, diagnostics: bool = False) -> SimulationResult:
    """Simulate the EMA with fault vector ``k`` on a diagnostic manoeuvre.

    ``fidelity`` is ``"hf"`` (docs/models.md §3) or ``"lf"`` (§4); ``dt`` defaults to
    ``params.dt_hf`` / ``params.dt_lf``. ``noise_std`` [A] adds seeded Gaussian noise to the
    measured current(s) after box averaging (``seed`` makes it reproducible), then digitises
    them with the current ADC of ``params`` (``adc_bits``, ``adc_full_scale``). ``realisation``
    selects the switching realisation (:func:`realisation_state`): 0 is the deterministic run,
    each r ≥ 1 an independent one with the same physics. ``diagnostics`` = True also computes
    the run-wide diagnostics (energies and peaks, ``SimulationResult.diagnostics``; empty
    otherwise): an optional output costs time in the step loop, so it is computed only when
    asked for, and the signals are the same either way.
    """
    kk = validate_fault_vector(k)
    fidelity = _check_fidelity(fidelity)
    man = get_manoeuvre(manoeuvre)
    params = _check_params(params)
    try:
        noise = float(noise_std)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"noise_std must be a number >= 0, got {noise_std!r}") from exc
    if not math.isfinite(noise) or noise < 0.0:
        raise ValueError(f"noise_std = {noise_std!r} is outside the allowed range [0, +inf) A")
    init = realisation_state(realisation, params)
    phys = physical_parameters(kk, params)
    step, sps = _resolve_dt(dt, fidelity, params, phys, man)
    n_out = man.n_samples
    cmd = command_samples(man, step, n_out * sps)
    t0 = time.perf_counter()
    if fidelity == "hf":
        raw = hf.run(phys, params, cmd, step, sps, n_out, init=init, diagnostics=diagnostics)
    else:
        raw = lf.run(phys, params, cmd, step, sps, n_out, init=init, diagnostics=diagnostics)
    wall = time.perf_counter() - t0
    return _result(raw, man, fidelity, kk, step, params, wall, realisation, diagnostics,
                   noise=noise, seed=seed)


def _simulate_item(item: tuple) -> SimulationResult:
    k, fidelity, manoeuvre, params, dt, realisation, diagnostics = item
    return simulate(k, fidelity=fidelity, manoeuvre=manoeuvre, params=params, dt=dt,
                    realisation=realisation, diagnostics=diagnostics)


def _simulate_hf_block(item: tuple) -> list[SimulationResult]:
    """Rows of one HF block in lock step (``hf.run_batch``); same results as :func:`simulate`."""
    KK, man, params, dt, reals, diagnostics = item
    phys = [physical_parameters(row, params) for row in KK]
    step, sps = _resolve_dt(dt, "hf", params, phys[0], man)
    n_out = man.n_samples
    cmd = command_samples(man, step, n_out * sps)
    inits = np.array([realisation_state(r, params) for r in reals])
    t0 = time.perf_counter()
    raws = hf.run_batch(phys, params, cmd, step, sps, n_out, inits, diagnostics=diagnostics)
    wall = (time.perf_counter() - t0) / len(raws)
    return [_result(raw, man, "hf", row, step, params, wall, r, diagnostics)
            for raw, row, r in zip(raws, KK, reals, strict=True)]


def simulate_batch(K: object, fidelity: str = "hf", manoeuvre: str | Manoeuvre = "default",
                   params: EMAParameters | None = None, dt: float | None = None,
                   workers: int | None = None, realisations: object = 0,
                   diagnostics: bool = False) -> list[SimulationResult]:
    """Simulate every row of ``K`` (n, 7) on a process pool (``mfdi_core.parallel``).

    Deterministic: result j equals ``simulate(K[j], ..., realisation=r_j)`` whatever
    ``workers`` is (every input is validated here, before any process starts). ``realisations``
    is one integer for every row or a sequence of n. HF rows run ``kernels_batch.LANES`` at a
    time in lock step (one pool item per group of lanes); LF rows one by one. The run-wide
    diagnostics are computed only when ``diagnostics`` is True (``wall_time_s`` of an HF row
    is its group's time over its rows).
    """
    KK = validate_fault_batch(K)
    fidelity = _check_fidelity(fidelity)
    man = get_manoeuvre(manoeuvre)
    params = _check_params(params)
    for row in KK:  # reject a bad step before starting workers
        _resolve_dt(dt, fidelity, params, physical_parameters(row, params), man)
    reals = np.broadcast_to(np.asarray(realisations), (KK.shape[0],)).tolist()
    for r in reals:
        realisation_state(r, params)
    if fidelity == "lf":
        items = [(row, fidelity, man, params, dt, r, diagnostics)
                 for row, r in zip(KK, reals, strict=True)]
        return map_ordered(_simulate_item, items, workers=workers)
    lanes = kernels_batch.LANES
    blocks = [(KK[s:s + lanes], man, params, dt, reals[s:s + lanes], diagnostics)
              for s in range(0, KK.shape[0], lanes)]
    return [res for block in map_ordered(_simulate_hf_block, blocks, workers=workers)
            for res in block]
