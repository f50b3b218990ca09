"""Space-filling designs on the fault box [0, 1]^7.

Two designs, one home:

* :func:`latin_hypercube` — a plain Latin hypercube (McKay, Beckman & Conover 1979), used for
  the initial designs of the Bayesian loop.
* :func:`scaled_lhs` — the "scaled Latin hypercube" of incipient faults (Berri et al., AIAA
  SciTech 2019 idea; exact transformation not published, so the law is the project's [A]
  choice, docs/models.md §8 option 1): draw a standard LHS ``x`` and map the damage
  magnitudes component-wise, ``k_i = x_i ** gamma`` for i = 1..6, which keeps the per-dimension
  stratification and gives the marginal density ``p(k) ∝ k**(1/gamma - 1)`` (highest near the
  nominal k = 0). ``k7`` (eccentricity phase) is angular and stays uniform.
"""
from __future__ import annotations

import numpy as np
from scipy.stats import qmc

#: Default exponent of the scaled LHS [A] (2–3 is the plausible range, docs/models.md §8).
DEFAULT_GAMMA = 2.0


def latin_hypercube(n: int, d: int = 7, seed: int | None = 0) -> np.ndarray:
    """Return ``n`` points of a Latin hypercube in ``[0, 1]^d`` (scipy.stats.qmc, seeded)."""
    if n < 1 or d < 1:
        raise ValueError(f"latin_hypercube needs n >= 1 and d >= 1, got n={n}, d={d}")
    return qmc.LatinHypercube(d=d, seed=seed).random(n)


def scaled_lhs(n: int, seed: int | None = 0, gamma: float = DEFAULT_GAMMA,
               angular: tuple[int, ...] = (6,)) -> np.ndarray:
    """Return ``n`` incipient fault vectors of shape ``(n, 7)`` from the scaled LHS.

    ``k_i = x_i ** gamma`` for the magnitude components and ``k_i = x_i`` for the angular ones
    (default: index 6, the eccentricity phase k7), with ``x`` a seeded Latin hypercube.
    """
    if not np.isfinite(gamma) or gamma < 1.0:
        raise ValueError(f"scaled_lhs: gamma must be a finite number >= 1, got {gamma}")
    x = latin_hypercube(n, 7, seed)
    k = x ** gamma
    for j in angular:
        k[:, j] = x[:, j]
    return k
