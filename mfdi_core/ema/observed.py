"""The observed HF signal as a model of k, and its Jacobian J = ∂μ/∂k.

What is observed of a run is set by an *observation*: the full monitored current, or the values
an encoding map keeps (:func:`observe`; a multi-channel map, or the full signal of some
channels, says which channel each value comes from through ``value_channels``).
:class:`ObservedModel` simulates rows of k in given switching realisations and observes them;
:func:`expected` averages R fresh realisations, μ̂(k), the *expected* signal
(``docs/identifiability.md`` §1). J must be the derivative of that expected signal: central
differences with a step large against the switching floor, each side the mean of R
realisations (:func:`central_jacobian`, :func:`observed_jacobian`). Below the compression
(the Fisher selector's Jacobians) and the diagnosis (its local stage).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mfdi_core.ema.faults import validate_fault_vector

#: Central-difference step for J: large against the switching floor
#: (``docs/identifiability.md`` §3 used 0.03). The J-noise correction of F needs many
#: realisations where the information is small: for the 40-point map the friction bound at
#: k0 measured 0.025 (4 per side, step 0.03), 0.027 (8, 0.05), 0.0098 (16, 0.05) — use 16+
#: there; the full signal is stable from 6.
JACOBIAN_STEP = 0.05


def observe(result: Any, encoding_map: Any | None = None) -> np.ndarray:
    """What the diagnosis observes of a simulation: the map's values, or the full current.

    A map with an ``observe(result)`` method (multi-channel) decides itself; a DMD–SOM map of I
    keeps ``transform(result.current)``.
    """
    if encoding_map is None:
        return np.asarray(result.current, dtype=float)
    custom = getattr(encoding_map, "observe", None)
    if custom is not None:
        return np.asarray(custom(result), dtype=float)
    return np.asarray(encoding_map.transform(result.current, manoeuvre=result.manoeuvre),
                      dtype=float)


class ObservedModel:
    """``model(K (m, 7), realisations (m,)) -> (m, n)``: simulate each row, then observe it.

    The model the local stage and the campaigns call: every row its own switching
    realisation (:func:`mfdi_core.ema.simulate`), observed through a map or a full signal
    (``FullSignal``). One call is one batch: its rows run ``LANES`` at a time in lock step,
    the groups spread over ``workers`` processes (:func:`mfdi_core.ema.run_blocks.simulate_rows`,
    default all CPUs). Picklable.
    """

    def __init__(self, observation: Any, fidelity: str = "hf", params: Any = None,
                 manoeuvre: str | None = None, workers: int | None = None) -> None:
        self.observation = observation
        self.fidelity = fidelity
        self.params = params
        self.manoeuvre = manoeuvre if manoeuvre is not None else \
            observation.manoeuvre.split("@")[0]
        self.workers = workers
        self.runs = 0
        self.model_s = 0.0

    def __call__(self, K: np.ndarray, realisations: Sequence[int] | np.ndarray) -> np.ndarray:
        from mfdi_core.ema.run_blocks import simulate_rows

        K = np.clip(np.atleast_2d(np.asarray(K, float)), 0.0, 1.0)
        runs = simulate_rows(K, np.asarray(realisations), self.fidelity, self.manoeuvre,
                             params=self.params, workers=self.workers)
        self.runs += len(runs)
        self.model_s += float(sum(r.wall_time_s for r in runs))
        return np.array([observe(r, self.observation) for r in runs])


#: ``model(K (m, 7), realisations (m,)) -> (m, n)`` observed HF signals (NaN rows: failed runs).
RealisationModel = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Realisations:
    """Hands out switching-realisation numbers no other run of this diagnosis used."""

    def __init__(self, first: int) -> None:
        self.next = int(first)

    def take(self, n: int) -> np.ndarray:
        """``n`` fresh realisation numbers."""
        out = np.arange(self.next, self.next + int(n))
        self.next += int(n)
        return out


def expected(model: RealisationModel, K: np.ndarray, R: int, reals: Realisations
             ) -> np.ndarray:
    """μ̂ of every row of K: the mean of R runs with fresh realisations, shape (m, n)."""
    K = np.atleast_2d(np.asarray(K, float))
    rows = np.repeat(K, R, axis=0)
    S = np.asarray(model(rows, reals.take(len(rows))), float)
    return S.reshape(len(K), R, -1).mean(axis=1)


def central_jacobian(model: RealisationModel, c: np.ndarray, step: float, R: int,
                     reals: Realisations, bounds: tuple[object, object] = (0.0, 1.0)
                     ) -> np.ndarray:
    """J = ∂μ/∂c at c (n × len(c)): central differences of R-run means (one-sided at a bound).

    ``c`` is a fault vector (7, bounds [0, 1]) or any other input of ``model``, e.g. the
    relative parameter deviations of the unit calibration (``mfdi_core.fdi.calibration``) with
    their own bounds.
    """
    c = np.asarray(c, float)
    d = c.size
    lo = np.clip(c - step, *bounds)
    hi = np.clip(c + step, *bounds)
    plus = np.tile(c, (d, 1))
    minus = plus.copy()
    idx = np.arange(d)
    plus[idx, idx] = hi
    minus[idx, idx] = lo
    mu = expected(model, np.vstack([plus, minus]), R, reals)
    return ((mu[:d] - mu[d:]) / (hi - lo)[:, None]).T


def observed_jacobian(k: object, observation: Any, step: float = JACOBIAN_STEP,
                      realisations: int = 4, params: Any = None, manoeuvre: str | None = None,
                      workers: int | None = None) -> np.ndarray:
    """J = ∂μ/∂k (n × 7) of the ``observation`` by central differences of the
    realisation-averaged signal.

    Each side of a difference is the mean of ``realisations`` independent HF runs (the two
    sides use different realisations, so their switching noise does not cancel by accident).
    At a bound the difference is one-sided over the same total step.
    """
    kk = validate_fault_vector(k)
    h = float(step)
    if not 0.0 < h <= 0.25:
        raise ValueError(f"step must be in (0, 0.25], got {step!r}")
    model = ObservedModel(observation, "hf", params, manoeuvre=manoeuvre, workers=workers)
    return central_jacobian(model, kk, h, int(realisations), Realisations(1))
