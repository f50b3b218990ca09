"""The stop rules of the loop (docs/mfbo.md §1.3).

``stop_reason`` of a run: ``"budget"`` (spent >= budget); ``"target"`` (best f_L <= target);
``"converged"`` — the top-level EI (un-weighted, at the chosen point) stayed below
``acq_tol · (max f_L − min f_L)`` for ``patience`` consecutive iterations; ``"max_iter"``;
``"wall_time"``; and, decided by the loop itself, ``"no_data"`` (every evaluation failed) and
``"model_error"`` (the surrogate could not be fitted). A run has *converged* when it stopped on
``"target"`` or ``"converged"``.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mfdi_core.bayes.observations import Observations
from mfdi_core.bayes.options import StopOptions

CONVERGED_REASONS = ("target", "converged")


class StopRules:
    """The rules of :class:`StopOptions` plus the budget, with the stall count of ``acq_tol``."""

    def __init__(self, options: StopOptions, budget: float) -> None:
        self.options = options
        self.budget = float(budget)
        self.stall = 0

    def observe(self, ei_top: Sequence[float], data: Observations) -> None:
        """Count an iteration whose chosen points all had top-level EI below the tolerance
        (relative to the observed range of f_L, or of all values with < 2 top-level ones)."""
        y_top = data.y[data.top()]
        scale = float(np.ptp(y_top)) if len(y_top) > 1 else float(np.ptp(data.y) or 1.0)
        if max(ei_top) < self.options.acq_tol * max(scale, 1e-300):
            self.stall += 1
        else:
            self.stall = 0

    def reason(self, best_value: float | None, spent: float, iteration: int,
               elapsed_s: float) -> str | None:
        """The first rule that fires, in the order target, budget, max_iter, wall time,
        convergence; None to go on."""
        o = self.options
        if o.target is not None and best_value is not None and best_value <= o.target:
            return "target"
        if spent >= self.budget - 1e-12:
            return "budget"
        if o.max_iter is not None and iteration >= o.max_iter:
            return "max_iter"
        if o.max_wall_s is not None and elapsed_s >= o.max_wall_s:
            return "wall_time"
        if o.acq_tol > 0 and self.stall >= o.patience:
            return "converged"
        return None
