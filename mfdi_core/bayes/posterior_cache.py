"""The posterior of a fixed point set at every level, and the version counter that keys it."""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

#: Process-wide factor versions: every factorisation/update gets a fresh one (cache keys).
FACTOR_VERSIONS = itertools.count(1)

@dataclass
class PosteriorCache:
    """Posterior quantities of a fixed point set E at every level (original output units).

    ``mean``, ``var``, ``cov_top`` have shape ``(L, m)``; ``v`` holds ``L⁻¹ k_{(E,l)}`` with
    shape ``(L, N, m)`` (standardised units) for the rank-1 fantasy updates.
    """

    u: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    cov_top: np.ndarray
    v: np.ndarray


def concat_caches(a: PosteriorCache, b: PosteriorCache) -> PosteriorCache:
    """Posterior caches of two point sets side by side."""
    return PosteriorCache(u=np.vstack([a.u, b.u]), mean=np.hstack([a.mean, b.mean]),
                          var=np.hstack([a.var, b.var]), cov_top=np.hstack([a.cov_top, b.cov_top]),
                          v=np.concatenate([a.v, b.v], axis=2))
