"""What a run reports besides its best observation: the plug-in estimate and a refinement.

* :func:`posterior_minimiser` — the observed top-level point of least posterior mean μ_L(x).
  For noisy objectives the best *observation* is biased low (it is the luckiest draw); the
  minimiser of the posterior mean over the sampled points is the rule Picheny, Wagner &
  Ginsbourger (2013, "A benchmark of kriging-based infill criteria for noisy optimization",
  SMO 48:607) recommend.
* :func:`nelder_mead_refine` — a bounded Nelder–Mead search on the top level from the
  incumbent, a fixed number of calls [A]; reported apart from the loop's own estimate.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mfdi_core.bayes.mfgp import AR1MFGP

#: Edge of the initial Nelder–Mead simplex in unit coordinates [A].
SIMPLEX_STEP = 0.05


def posterior_minimiser(model: AR1MFGP, x_top: np.ndarray, top_level: int
                        ) -> tuple[np.ndarray, float]:
    """The row of ``x_top`` (unit coordinates) of least μ_top, and that posterior mean."""
    mu, _ = model.predict(x_top, top_level)
    i = int(np.argmin(mu))
    return x_top[i], float(mu[i])


def nelder_mead_refine(evaluate: Callable[[np.ndarray], float], x0: np.ndarray,
                       max_evals: int) -> None:
    """Minimise ``evaluate`` over the unit box from ``x0`` with at most ``max_evals`` calls.

    The initial simplex steps ``SIMPLEX_STEP`` along each axis (backwards where that would
    leave the box); non-finite values count as 1e300. The caller keeps the evaluations (the
    result is the best of them), so nothing is returned.
    """
    from scipy.optimize import minimize

    d = len(x0)
    simplex = [x0]
    for j in range(d):
        e = x0.copy()
        e[j] = x0[j] + SIMPLEX_STEP if x0[j] + SIMPLEX_STEP <= 1.0 else x0[j] - SIMPLEX_STEP
        simplex.append(e)

    def f(u: np.ndarray) -> float:
        v = evaluate(np.clip(u, 0, 1))
        return float(v) if np.isfinite(v) else 1e300

    minimize(f, x0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
             options={"maxfev": max_evals, "initial_simplex": np.array(simplex),
                      "xatol": 1e-6, "fatol": 0.0})
