"""The observations of a run in unit coordinates: points, their levels, their values."""
from __future__ import annotations

import numpy as np


class Observations:
    """Successful evaluations of every level (failed ones are not kept here).

    ``X`` is ``(N, d)`` in the unit box, ``lev`` the level of each row (0 = lowest), ``y`` the
    raw objective values.
    """

    def __init__(self, d: int, n_levels: int) -> None:
        self.n_levels = int(n_levels)
        self.X = np.empty((0, d))
        self.lev = np.empty(0, int)
        self.y = np.empty(0)

    def __len__(self) -> int:
        return len(self.y)

    def add(self, level: int, u: np.ndarray, values: np.ndarray) -> None:
        """Append the finite values of one call at ``level`` (rows ``u``)."""
        ok = np.isfinite(values)
        if np.any(ok):
            self.X = np.vstack([self.X, u[ok]])
            self.lev = np.concatenate([self.lev, np.full(int(np.sum(ok)), level)])
            self.y = np.concatenate([self.y, values[ok]])

    def top(self) -> np.ndarray:
        """Mask of the top-level rows."""
        return self.lev == self.n_levels - 1

    def best(self) -> tuple[np.ndarray, float] | None:
        """Best observed top-level point (unit coordinates) and value, None before any."""
        top = self.top()
        if not np.any(top):
            return None
        i = int(np.argmin(np.where(top, self.y, np.inf)))
        return self.X[i], float(self.y[i])
