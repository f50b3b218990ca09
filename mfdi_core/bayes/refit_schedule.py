"""When the loop re-estimates the surrogate's hyperparameters θ, and when it only conditions.

Model schedule [A] (the loop overhead must stay small and flat in N; docs/mfbo.md §3.6 item 6):

* **update** (every iteration without a refit): :meth:`AR1MFGP.update` appends the new points
  to the Cholesky factor at fixed θ and fixed output standardisation — the posterior is exactly
  the one a fresh factorisation at that θ gives;
* **warm refit**: θ by MLE from the previous θ (one L-BFGS-B run, ≤ 30 iterations) once the
  data have grown by ``refit_growth`` (default 10 %, at least one point) since the last fit —
  every iteration while N < 10, every 20th at N = 200;
* **full refit**: warm start plus one random restart (≤ 100 iterations) once N has grown by the
  factor ``restart_growth`` (default 2) since the last full refit — O(log N) of them per run.
  The first fit uses three random starts; a fit that fails numerically is retried cold.
"""
from __future__ import annotations

import numpy as np

from mfdi_core.bayes.mfgp import AR1MFGP
from mfdi_core.bayes.observations import Observations
from mfdi_core.bayes.options import SurrogateOptions


class RefitSchedule:
    """The surrogate of a run: refitted on the schedule above, updated in between."""

    def __init__(self, n_levels: int, noise_std: np.ndarray, options: SurrogateOptions,
                 seed: int) -> None:
        self.n_levels = int(n_levels)
        self.noise_std = noise_std
        self.fit_noise = options.fit_noise
        self.y_transform = options.y_transform
        self.refit_growth = options.refit_growth
        self.restart_growth = options.restart_growth
        self.seed = int(seed)
        self.theta: np.ndarray | None = None
        self.model: AR1MFGP | None = None
        self._n_refit = 0               # N at the last θ estimate
        self._n_full = 0                # N at the last full (multi-start) estimate

    def model_units(self, y: np.ndarray) -> np.ndarray:
        """Observed values in the model's units (after ``y_transform``)."""
        return y if self.y_transform is None else np.asarray(self.y_transform(y), float)

    def model_for(self, data: Observations, iteration: int) -> tuple[AR1MFGP, str]:
        """Return (model, what was done: "full" | "warm" | "update" | "none")."""
        n = len(data.y)
        m = self.model
        if m is not None and m.n_train == n:
            return m, "none"
        y = self.model_units(data.y)
        full = m is None or self.theta is None or n >= self.restart_growth * self._n_full
        warm = n - self._n_refit >= max(1.0, self.refit_growth * self._n_refit)
        if m is not None and not (full or warm):
            k = m.n_train
            try:
                m.update(data.X[k:], data.lev[k:], y[k:])
                return m, "update"
            except (np.linalg.LinAlgError, ValueError):
                full = True
        model = AR1MFGP(self.n_levels, noise_std=self._noise_in_model_units(),
                        fit_noise=self.fit_noise, seed=self.seed + iteration)
        nr = 3 if self.theta is None else (1 if full else 0)
        try:
            model.fit(data.X, data.lev, y, warm_start=self.theta, n_restarts=nr,
                      maxiter=100 if full else 30)
        except np.linalg.LinAlgError:
            model.fit(data.X, data.lev, y, n_restarts=3)
            full = True
        self.theta = model.theta
        self.model = model
        self._n_refit = n
        if full:
            self._n_full = n
        return model, "full" if full else "warm"

    def _noise_in_model_units(self) -> np.ndarray:
        return self.noise_std if self.y_transform is None else np.zeros(self.n_levels)
