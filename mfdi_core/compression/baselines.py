"""Baseline point selectors compared with the paper's DMD–SOM at equal point counts.

* **Uniform decimation** (``docs/compression.md`` §5.2): ``idx = round(linspace(0, n_e − 1, n_p))``.
* **Q-DEIM** (Drmač & Gugercin, "A new selection operator for the discrete empirical
  interpolation method", SIAM J. Sci. Comput. 38(2), 2016): the first ``n_p`` pivots of the QR
  factorisation with column pivoting of ``U_pᵀ``, ``U_p`` the first ``n_p`` POD modes of the
  centred snapshots: ``U_pᵀ Π = Q R``, ``idx = sort(Π[:n_p])``. It maximises (greedily) the volume
  of ``U_p[idx]`` and hence bounds the interpolation error amplification
  ``||(U_p[idx])⁻¹||₂``.
* **Gappy-POD decoding** (Everson & Sirovich, JOSA A 12, 1995): the least-squares
  reconstruction ``y ≈ ȳ + U_r (U_r[idx])⁺ (ŷ − ȳ[idx])``, used for the reconstruction metric.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg


def uniform_indices(n_e: int, n_points: int) -> np.ndarray:
    """Evenly spaced sample indices ``round(linspace(0, n_e − 1, n_points))`` (unique, sorted)."""
    if not 1 <= n_points <= n_e:
        raise ValueError(f"uniform decimation needs 1 <= n_points <= n_e = {n_e}, got {n_points}")
    idx = np.unique(np.round(np.linspace(0, n_e - 1, n_points)).astype(np.int64))
    return idx


def qdeim_indices(U: np.ndarray, n_points: int) -> np.ndarray:
    """Q-DEIM points: pivots of ``qr(U[:, :n_points]ᵀ, pivoting=True)`` (sorted)."""
    U = np.asarray(U, dtype=float)
    if n_points > U.shape[1]:
        raise ValueError(f"Q-DEIM with {n_points} points needs at least {n_points} POD modes, "
                         f"but the snapshots give only {U.shape[1]} (fewer samples than modes)")
    if n_points > U.shape[0]:
        raise ValueError(f"Q-DEIM: {n_points} points exceed the {U.shape[0]} signal samples")
    _, _, piv = scipy.linalg.qr(U[:, :n_points].T, pivoting=True, mode="economic")
    return np.sort(piv[:n_points]).astype(np.int64)


def gappy_reconstruct(values: np.ndarray, idx: np.ndarray, mean: np.ndarray,
                      basis: np.ndarray) -> np.ndarray:
    """Full signals from their values at ``idx``: ``ȳ + U (U[idx])⁺ (ŷ − ȳ[idx])``.

    ``values`` is ``(n_p,)`` or ``(n, n_p)``; returns ``(n_e,)`` or ``(n, n_e)``.
    """
    v = np.atleast_2d(np.asarray(values, dtype=float))
    coef = np.linalg.lstsq(basis[idx], (v - mean[idx][None, :]).T, rcond=None)[0]
    out = mean[None, :] + (basis @ coef).T
    return out[0] if np.ndim(values) == 1 else out
