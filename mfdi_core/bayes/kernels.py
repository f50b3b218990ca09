"""Squared-exponential ARD kernel and the linear-algebra helpers shared by the GPs.

Kernel (Rasmussen & Williams 2006, GPML eq. 5.1, "automatic relevance determination")::

    k(x, x') = sigma_f^2 * exp(-1/2 * sum_d (x_d - x'_d)^2 / ell_d^2)

Derivatives used by the marginal-likelihood gradient (hyperparameters in log space)::

    dk / d log ell_d   = k * (x_d - x'_d)^2 / ell_d^2
    dk / d log sigma_f = 2 k

Jitter policy [A] (one home, used by :mod:`mfdi_core.bayes.gp` and :mod:`mfdi_core.bayes.mfgp`):
a small diagonal ``jitter`` (relative to the unit prior variance of the standardised outputs) is
always added; if the Cholesky factorisation still fails the jitter grows ×10 up to
``MAX_JITTER``. The jitter is *numerical* only: it is never treated as observation noise σ_ε and
never enters α2 (docs/mfbo.md §2.2, §3.6 item 3).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError, cho_solve, cholesky, solve_triangular

#: Jitter always added to the diagonal (standardised units) [A].
BASE_JITTER = 1e-8
#: Largest jitter the escalation policy tries before giving up [A].
MAX_JITTER = 1e-3


def sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-dimension squared differences, shape ``(n_a, n_b, d)``."""
    return (a[:, None, :] - b[None, :, :]) ** 2


def se_ard(a: np.ndarray, b: np.ndarray, lengthscales: np.ndarray, variance: float) -> np.ndarray:
    """ARD squared-exponential covariance matrix ``k(a_i, b_j)``, shape ``(n_a, n_b)``."""
    a_s = a / lengthscales
    b_s = b / lengthscales
    r2 = (np.sum(a_s**2, axis=1)[:, None] + np.sum(b_s**2, axis=1)[None, :]
          - 2.0 * a_s @ b_s.T)
    np.maximum(r2, 0.0, out=r2)
    return variance * np.exp(-0.5 * r2)


def robust_cholesky(k: np.ndarray, jitter: float = BASE_JITTER) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of ``k + jitter*I`` with the escalation policy; returns (L, jitter).

    Raises :class:`numpy.linalg.LinAlgError` when even ``MAX_JITTER`` does not make the matrix
    positive definite (a genuine modelling error, e.g. NaN hyperparameters).
    """
    n = k.shape[0]
    j = float(jitter)
    while True:
        try:
            low = cholesky(k + j * np.eye(n), lower=True, check_finite=True)
            return low, j
        except (LinAlgError, ValueError):
            if j >= MAX_JITTER:
                raise np.linalg.LinAlgError(
                    f"covariance not positive definite even with jitter {j:g}") from None
            j = max(j * 10.0, 1e-10)


def chol_solve(low: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``(L L^T) x = b`` given the lower factor ``L``."""
    return cho_solve((low, True), b, check_finite=False)


def tri_solve(low: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``L x = b`` (forward substitution)."""
    return solve_triangular(low, b, lower=True, check_finite=False)
