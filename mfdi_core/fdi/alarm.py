"""The alarm rule of the onboard diagnosis: one level per fault mode and one for the fit (pure).

Levels are the integers of ``diagnostic_msgs/DiagnosticStatus`` (:data:`OK` 0, :data:`WARN` 1,
:data:`ERROR` 2); the diagnosis node turns them into the message's byte constants, nothing here
knows ROS.

Per fault mode *i* with thresholds ``warn_i ≤ error_i`` (a threshold above 1 never fires, k is
in [0, 1]):

* **point-estimate rule** (no uncertainty: the paper's global scheme alone, seed paper §III.B):
  ``level_i = ERROR if k_i ≥ error_i, WARN if k_i ≥ warn_i, else OK``;
* **interval rule** (after the local stage, which gives ``σ_i = k_std_i``,
  :mod:`mfdi_core.fdi.local_stage`): the same comparison on the lower 95 % bound
  ``ℓ_i = clip(k_i − z·σ_i, 0, 1)`` with ``z = Φ⁻¹(0.975) ≈ 1.96`` (or the ``k_low`` the
  diagnosis gives), so that noise alone never raises an alarm. The fault is *identifiable* when
  ``σ_i`` and ``ℓ_i`` are finite and the interval is narrow enough, ``2·z·σ_i ≤
  max_interval_width`` (before clipping); a fault whose ``σ_i`` is unknown is OK and not
  identifiable.

The fit (:func:`adequacy_level`): WARN when the local stage ran and its χ² p-value is unknown or
below ``p_min`` (the residual is not explained by the noise model: another basin or a
model-form error), else OK.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

OK, WARN, ERROR = 0, 1, 2
#: Two-sided 95 % normal quantile Φ⁻¹(0.975) (the interval of ``FaultEstimate.k_low/k_high``).
Z95 = 1.959963984540054


@dataclass(frozen=True)
class FaultAlarm:
    """The level of one fault mode and whether its estimate is identifiable."""

    level: int
    identifiable: bool


def threshold_level(value: float, warn: float, error: float) -> int:
    """``ERROR if value ≥ error, WARN if value ≥ warn, else OK``."""
    return ERROR if value >= error else WARN if value >= warn else OK


def interval_95(k: Sequence[float], k_std: Sequence[float],
                k_low: Sequence[float] | None = None, k_high: Sequence[float] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """The 95 % bounds ``clip(k ∓ z·σ, 0, 1)``, or the given ``k_low`` / ``k_high`` (each
    used when not None nor empty)."""
    kk, sd = np.asarray(k, dtype=float), np.asarray(k_std, dtype=float)
    low = np.clip(kk - Z95 * sd, 0.0, 1.0) if k_low is None or len(k_low) == 0 \
        else np.asarray(k_low, dtype=float)
    high = np.clip(kk + Z95 * sd, 0.0, 1.0) if k_high is None or len(k_high) == 0 \
        else np.asarray(k_high, dtype=float)
    return low, high


def fault_alarms(k: Sequence[float], warn: Sequence[float], error: Sequence[float], *,
                 max_interval_width: float, k_std: Sequence[float] | None = None,
                 k_low: Sequence[float] | None = None) -> list[FaultAlarm]:
    """The :class:`FaultAlarm` of each fault mode (module doc): the interval rule when
    ``k_std`` is given (not None nor empty), else the point-estimate rule.

    ``warn``, ``error``: one threshold per fault mode (``ValueError`` when their lengths differ
    from ``k``'s)."""
    kk = [float(v) for v in k]
    if len(warn) != len(kk) or len(error) != len(kk):
        raise ValueError(f"{len(kk)} fault modes but {len(warn)} WARN and {len(error)} ERROR "
                         "thresholds")
    if k_std is None or len(k_std) == 0:
        return [FaultAlarm(threshold_level(v, w, e), True)
                for v, w, e in zip(kk, warn, error, strict=True)]
    sd = np.asarray(k_std, dtype=float)
    if sd.shape != (len(kk),):
        raise ValueError(f"{len(kk)} fault modes but k_std has shape {sd.shape}")
    low, _ = interval_95(kk, sd, k_low)
    out = []
    for i, (w, e) in enumerate(zip(warn, error, strict=True)):
        known = bool(np.isfinite(sd[i]) and np.isfinite(low[i]))
        identifiable = known and 2.0 * Z95 * sd[i] <= max_interval_width
        out.append(FaultAlarm(threshold_level(low[i], w, e) if known else OK, identifiable))
    return out


def adequacy_level(p_value: float, p_min: float, local_stage_ran: bool = True) -> int:
    """The level of the fit (module doc): OK without a local stage; WARN when its χ² p-value
    is unknown (NaN) or below ``p_min``; else OK."""
    if not local_stage_ran:
        return OK
    return WARN if not np.isfinite(p_value) or p_value < p_min else OK
