"""The discrepancy δ between the reference and a monitoring compressed signal — one home.

Seed paper eq. 7 and §III.B::

    δ(k, x̂) = || ŷ(k*, x̂) − y_M(k, x̂) ||_2

evaluated only on the n informative samples x̂ of the encoding map (``EncodingMap.transform``).
The campaign metrics of the paper (eqs 22–23) live here as well: the relative inference error
``e(k_i) = |k_i* − k̃_i| / k_i* · 100`` and δ* = min δ.
"""
from __future__ import annotations

import numpy as np


def discrepancy(reference: np.ndarray, signals: np.ndarray) -> np.ndarray:
    """δ for one signal ``(n,)`` (returns a float array of shape ``()``) or a batch ``(m, n)``.

    Raises ``ValueError`` when the lengths differ or the reference is not finite; rows of
    ``signals`` that contain NaN/inf give NaN (the caller records them as failed evaluations).
    """
    ref = np.asarray(reference, float)
    if ref.ndim != 1 or ref.size == 0 or not np.all(np.isfinite(ref)):
        raise ValueError(f"reference must be a finite 1-D array, got shape {ref.shape}")
    sig = np.asarray(signals, float)
    if sig.shape[-1:] != ref.shape or sig.ndim not in (1, 2):
        raise ValueError(f"signals of shape {sig.shape} do not match the reference length "
                         f"{ref.size}")
    d = np.sqrt(np.sum((sig - ref) ** 2, axis=-1))
    return np.where(np.all(np.isfinite(sig), axis=-1), d, np.nan)


def relative_error(k_true: np.ndarray, k_est: np.ndarray) -> np.ndarray:
    """Paper eq. 22, per component, in percent: ``|k_i* − k̃_i| / k_i* · 100``.

    Components with ``k_i* == 0`` give ``inf`` unless the estimate is exact (then 0).
    """
    kt = np.asarray(k_true, float)
    ke = np.asarray(k_est, float)
    err = np.abs(kt - ke)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(kt != 0, err / np.abs(kt) * 100.0, np.where(err == 0, 0.0, np.inf))
