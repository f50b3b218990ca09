"""Fisher-information (D-optimal) selection of the observed values: greedy, own code.

Problem. The diagnosis observes the values ``y_S`` of a set ``S`` of candidate values (samples
of one or several channels) and estimates the fault vector k ∈ R^p from them. For independent
Gaussian noise of sd ``σ_i`` per value, the Fisher information at a fault ``k_f`` is
(Kay 1993, eq. 3.31)

    F_f(S) = Σ_{i∈S} g_fi g_fiᵀ,      g_fi = J_f[i, :]ᵀ / σ_i     (J_f = ∂μ/∂k at k_f),

and the Cramér–Rao bound is ``sqrt(diag F⁻¹)``. With Jacobians at ``F`` training faults
(scaled-LHS faults, as the map builder's training set), the selector solves the D-optimal
design problem (Fedorov, *Theory of Optimal Experiments*, 1972, ch. 2; Joshi & Boyd, "Sensor
selection via convex optimization", IEEE Trans. Signal Process. 57(2):451–462, 2009, eq. (2))

    maximise_{S, |S| = n}   φ(S) = log det( M(S) ),
    M(S) = ε I + (1/F) Σ_f F_f(S) = ε I + Σ_{i∈S} A_i,    A_i = (1/F) Σ_f g_fi g_fiᵀ,

(the mean of the Fisher information over the training faults). ``ε I`` (ε > 0) keeps φ finite
while fewer than p values are chosen; ``ε = eps · tr(Σ_i A_i) / (p · n_candidates)``, i.e.
``eps`` times the mean diagonal information of one candidate value (default 1e-3) [A].

Greedy algorithm. Start from ``S = ∅``, ``M = ε I``; at each step add the candidate with the
largest gain

    Δ_i = log det(M + A_i) − log det M = log det(I_p + L⁻¹ A_i L⁻ᵀ),    M = L Lᵀ,

(matrix determinant lemma; for one training fault ``A_i = g_i g_iᵀ`` is rank one and
``Δ_i = log(1 + g_iᵀ M⁻¹ g_i)``, the classical rank-one update of Fedorov's exchange
algorithms; with F faults ``A_i`` has rank ≤ min(F, p) and the p × p form above is used).
``M`` is p × p, so its Cholesky factor is simply recomputed after each pick. φ(S) − φ(∅) is
monotone and submodular in ``S`` (Shamaiah, Banerjee & Vikalo, "Greedy sensor selection:
leveraging submodularity", IEEE CDC 2010), so the greedy set reaches at least (1 − 1/e) of the
optimal gain. Ties are broken by the lowest candidate index (deterministic). The greedy order is
nested: the first ``m`` picks are the greedy answer for ``m`` points.

Cost: one p × p Cholesky per candidate per step, ``O(n · n_candidates · p³)`` in all (about 1 s
for 480 picks among 3600 candidates, p = 7).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

#: Default relative regularisation ``eps`` of ``M(S) = εI + Σ A_i`` (module doc) [A].
DEFAULT_EPS = 1e-3


def _weighted(J: np.ndarray, sd: np.ndarray | float) -> np.ndarray:
    """``G[f, i, :] = J[f, i, :] / σ_i`` with J given as (n, p) or (F, n, p)."""
    JJ = np.asarray(J, dtype=float)
    if JJ.ndim == 2:
        JJ = JJ[None]
    if JJ.ndim != 3 or JJ.shape[1] < 1 or JJ.shape[2] < 1:
        raise ValueError(f"J must have shape (n_values, p) or (n_faults, n_values, p), got "
                         f"{np.shape(J)}")
    if not np.isfinite(JJ).all():
        raise ValueError("J contains NaN/inf")
    s = np.broadcast_to(np.asarray(sd, dtype=float), (JJ.shape[1],))
    if not np.isfinite(s).all() or (s <= 0).any():
        raise ValueError("noise sd must be finite and > 0 for every value")
    return JJ / s[None, :, None]


def information_matrices(J: np.ndarray, sd: np.ndarray | float) -> np.ndarray:
    """``A_i = (1/F) Σ_f g_fi g_fiᵀ`` for every candidate value: shape (n_values, p, p)."""
    G = _weighted(J, sd)
    return np.einsum("fia,fib->iab", G, G) / G.shape[0]


def regularisation(A: np.ndarray, eps: float = DEFAULT_EPS) -> float:
    """``ε = eps · tr(Σ_i A_i) / (p · n)`` (module doc); a tiny positive floor if all is zero."""
    if not np.isfinite(eps) or eps <= 0:
        raise ValueError(f"eps must be a finite number > 0, got {eps!r}")
    n, p, _ = A.shape
    scale = float(np.trace(A.sum(axis=0))) / (p * n)
    return float(eps) * (scale if scale > 0 else 1.0)


def fisher_logdet(J: np.ndarray, sd: np.ndarray | float, idx: np.ndarray,
                  eps: float = DEFAULT_EPS) -> float:
    """φ(S) = log det(εI + Σ_{i∈S} A_i) of the values ``idx`` (ε as :func:`regularisation`)."""
    A = information_matrices(J, sd)
    e = regularisation(A, eps)
    idx = np.asarray(idx, dtype=np.int64)
    M = e * np.eye(A.shape[1]) + A[idx].sum(axis=0)
    sign, ld = np.linalg.slogdet(M)
    return float(ld) if sign > 0 else -np.inf


@dataclass(frozen=True)
class GreedySelection:
    """Result of :func:`greedy_d_optimal`.

    ``order``: the chosen candidate indices in the order they were picked; ``indices``: the
    same, sorted; ``logdet``: φ after each pick (``logdet[m-1]`` = φ of the first m picks);
    ``logdet0``: φ(∅) = p log ε; ``eps``: the absolute ε used.
    """

    order: np.ndarray
    logdet: np.ndarray
    logdet0: float
    eps: float

    @property
    def indices(self) -> np.ndarray:
        return np.sort(self.order)


def greedy_d_optimal(J: np.ndarray, sd: np.ndarray | float, n_points: int, *,
                     eps: float = DEFAULT_EPS, candidates: np.ndarray | None = None
                     ) -> GreedySelection:
    """Greedily choose ``n_points`` values maximising ``log det(εI + Σ_{i∈S} A_i)``.

    ``J``: Jacobians of the expected signal, ``(n_values, p)`` at one fault or
    ``(n_faults, n_values, p)`` at several (the information is averaged over faults);
    ``sd``: noise sd per value (scalar or ``(n_values,)``); ``candidates``: optional boolean
    mask or index array restricting the choice. See the module doc for the algorithm.
    """
    A = information_matrices(J, sd)
    n, p, _ = A.shape
    allowed = np.ones(n, dtype=bool)
    if candidates is not None:
        c = np.asarray(candidates)
        if c.dtype == bool:
            if c.shape != (n,):
                raise ValueError(f"candidate mask has shape {c.shape}, expected ({n},)")
            allowed = c.copy()
        else:
            allowed = np.zeros(n, dtype=bool)
            ci = c.astype(np.int64)
            if ci.size and (ci.min() < 0 or ci.max() >= n):
                raise ValueError(f"candidate indices must be in [0, {n}), got {ci.min()}.."
                                 f"{ci.max()}")
            allowed[ci] = True
    n_points = int(n_points)
    if not 1 <= n_points <= int(allowed.sum()):
        raise ValueError(f"n_points must be in [1, {int(allowed.sum())}] (the number of "
                         f"candidate values), got {n_points}")
    e = regularisation(A, eps)
    M = e * np.eye(p)
    order = np.empty(n_points, dtype=np.int64)
    trace = np.empty(n_points)
    logdet = p * np.log(e)
    logdet0 = logdet
    eye = np.eye(p)
    for m in range(n_points):
        Linv = scipy.linalg.solve_triangular(np.linalg.cholesky(M), eye, lower=True)
        # C_i = L⁻¹ A_i L⁻ᵀ for every candidate, then Δ_i = log det(I + C_i) by Cholesky (SPD)
        C = Linv @ A @ Linv.T
        C += np.transpose(C, (0, 2, 1))
        C *= 0.5
        gains = 2.0 * np.log(np.diagonal(np.linalg.cholesky(eye + C), axis1=1, axis2=2)
                             ).sum(axis=1)
        gains[~allowed] = -np.inf
        best = int(np.argmax(gains))
        order[m] = best
        allowed[best] = False
        M = M + A[best]
        M = 0.5 * (M + M.T)
        logdet = float(np.linalg.slogdet(M)[1])
        trace[m] = logdet
    return GreedySelection(order=order, logdet=trace, logdet0=float(logdet0), eps=e)
