"""Fit coordinates of the fault vector: the eccentricity as a Cartesian pair.

The eccentricity enters the HF model through ε_j(θm) = 1 + ζ cos(θm − φ + ψ_j) with ζ = ζmax k6,
φ = 2π k7 (``docs/models.md`` §3.3, option E2). Expanding the cosine,

    ε_j(θm) = 1 + ζ cos φ · cos(θm + ψ_j) + ζ sin φ · sin(θm + ψ_j),

the signal depends on the Cartesian pair (a, b) = (k6 cos 2πk7, k6 sin 2πk7) linearly to first
order, but on the polar pair (k6, k7) through a product: at k6 → 0 the phase has no effect, and
a Gauss–Newton iteration started at the wrong phase can only shrink k6 towards 0, where the
gradient of both vanishes (measured: local fits ending at k6 ≈ 0.02 for k6* = 0.85). The
local stage therefore iterates in

    u = (k1, …, k5, (1 + a)/2, (1 + b)/2) ∈ [0, 1]⁷,

keeping its box bounds; the inverse map clips the radius √(a² + b²) at 1 (the range of k6) and
gives k7 = atan2(b, a)/2π mod 1 (0 at the origin). The covariance returns to fault coordinates
by the delta method, Cov(k̂) = T Cov(û) Tᵀ with T = ∂k/∂u at û (Kay 1993, §3.8), so the phase's
sd grows as 1/k6: an absent eccentricity has no phase. [A, this project]

:func:`permuted_starts` gives the other orderings of a start's short-circuit triple, the
local stage's candidate basins.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

ECC, PHASE = 5, 6  #: indices of k6 (eccentricity amplitude) and k7 (its phase)


def to_fit(k: np.ndarray) -> np.ndarray:
    """u of each row of k (fault coordinates → fit coordinates; module doc)."""
    k = np.array(k, float)
    u = k.copy()
    ang = 2.0 * np.pi * k[..., PHASE]
    u[..., ECC] = 0.5 * (1.0 + k[..., ECC] * np.cos(ang))
    u[..., PHASE] = 0.5 * (1.0 + k[..., ECC] * np.sin(ang))
    return u


def to_fault(u: np.ndarray) -> np.ndarray:
    """k of each row of u (fit coordinates → fault coordinates; radius clipped at 1)."""
    u = np.array(u, float)
    k = u.copy()
    a = 2.0 * u[..., ECC] - 1.0
    b = 2.0 * u[..., PHASE] - 1.0
    k[..., ECC] = np.minimum(np.hypot(a, b), 1.0)
    k[..., PHASE] = np.mod(np.arctan2(b, a) / (2.0 * np.pi), 1.0)
    return k


def fault_jacobian(u: np.ndarray) -> np.ndarray:
    """T = ∂k/∂u at one u (7 × 7): identity but for the (k6, k7) block,

        ∂k6/∂(u6, u7) = 2 (a, b)/r (0 beyond r = 1),  ∂k7/∂(u6, u7) = 2 (−b, a)/(2π r²).

    At r = 0 the phase row is set for r = 1e-6 (an unbounded phase sd, as it should be).
    """
    u = np.asarray(u, float)
    a = 2.0 * u[ECC] - 1.0
    b = 2.0 * u[PHASE] - 1.0
    r = max(float(np.hypot(a, b)), 1e-6)
    T = np.eye(len(u))
    inside = 1.0 if r <= 1.0 else 0.0
    T[ECC, ECC], T[ECC, PHASE] = 2.0 * a / r * inside, 2.0 * b / r * inside
    T[PHASE, ECC], T[PHASE, PHASE] = -2.0 * b / (2 * np.pi * r ** 2), 2.0 * a / (2 * np.pi * r ** 2)
    return T


def covariance_to_fault(u: np.ndarray, cov_u: np.ndarray) -> np.ndarray:
    """Cov(k̂) = T Cov(û) Tᵀ (delta method, module doc)."""
    T = fault_jacobian(u)
    return T @ np.asarray(cov_u, float) @ T.T


def model_in_fit_coordinates(model: Callable[[np.ndarray, np.ndarray], np.ndarray]
                             ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The realisation model as a function of u: ``model(to_fault(U), realisations)``."""

    def at_u(U: np.ndarray, realisations: np.ndarray) -> np.ndarray:
        return model(to_fault(U), realisations)

    return at_u


def circular_difference(k_est: np.ndarray, k_true: np.ndarray) -> np.ndarray:
    """k_est − k_true with the phase component wrapped into [−0.5, 0.5) (k7 is an angle)."""
    d = np.asarray(k_est, float) - np.asarray(k_true, float)
    d[..., PHASE] = np.mod(d[..., PHASE] + 0.5, 1.0) - 0.5
    return d


def permuted_starts(k: np.ndarray) -> list[np.ndarray]:
    """k and the other orderings of its short-circuit triple (k3, k4, k5): 6 starts.

    I is nearly symmetric in the three phases, so the global stage often lands in the basin of
    another phase's short circuit (``docs/identifiability.md`` §5, §7); the permutations are
    the candidate basins. Duplicates (equal components) are dropped.
    """
    from itertools import permutations

    out: list[np.ndarray] = []
    for perm in permutations((2, 3, 4)):
        p = np.array(k, float)
        p[[2, 3, 4]] = np.asarray(k, float)[list(perm)]
        if not any(np.allclose(p, q) for q in out):
            out.append(p)
    return out
