"""Second compression stage: a self-organising map over ``T = [x, v_1, …, v_nw]`` (own code).

This is the paper's SOM stage (Di Fiore, Berri, Mainini §III.A.2, eqs. 5–6), implemented here as
a deterministic, vectorised **batch SOM** (Kohonen, "Essentials of the self-organizing map",
Neural Networks 37, 2013). MiniSom is only a test-time cross-check of the quantisation error.

* Winner (eq. 6): ``l(i) = argmin_j ||τ_i − w_j||₂`` for every row ``τ_i`` of ``T``.
* Batch update, epoch ``e``: ``w_c ← Σ_i h_{c,l(i)} τ_i / Σ_i h_{c,l(i)}`` with the Gaussian
  neighbourhood ``h_{cd} = exp(−||g_c − g_d||² / (2σ_e²))`` on the grid coordinates ``g`` and
  ``σ_e = σ_0 (σ_1/σ_0)^{e/(E−1)}``, ``σ_0 = max(shape)/2``, ``σ_1 = 0.5`` [A].
* Initialisation: linear (PCA) grid, ``w_{ab} = μ + a'·2s_1/√n·p_1 + b'·2s_2/√n·p_2`` with
  ``a', b' ∈ [−1, 1]`` and ``p_1, p_2`` the first principal directions of ``T`` (deterministic;
  the principal directions get a fixed sign).

Quality: quantisation error ``QE = mean_i ||τ_i − w_{l(i)}||`` and topographic error ``TE`` =
fraction of rows whose first and second winners are not grid neighbours (8-neighbourhood, as in
MiniSom's rectangular topology).

Selection of one informative sample per neuron (``docs/compression.md`` §4.1 step 7, a documented
project choice [A], switchable): ``rule='prototype'`` keeps the member nearest the weight vector,
``rule='maxvar'`` the member with the largest fault sensitivity (across-snapshot variance).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RULES = ("maxvar", "prototype")


def grid_shape(n_neurons: int) -> tuple[int, int]:
    """``(a, n/a)`` with ``a`` the largest divisor of ``n`` not above ``√n`` (a chain if prime)."""
    if n_neurons < 1:
        raise ValueError(f"a SOM needs at least one neuron, got {n_neurons}")
    a = int(np.floor(np.sqrt(n_neurons)))
    while n_neurons % a:
        a -= 1
    return a, n_neurons // a


def _grid(shape: tuple[int, int]) -> np.ndarray:
    mx, my = shape
    ii, jj = np.meshgrid(np.arange(mx), np.arange(my), indexing="ij")
    return np.column_stack([ii.ravel(), jj.ravel()]).astype(float)


def pca_init(T: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Linear initialisation of the weights on the plane of the first two principal directions.

    The longer grid side follows the first principal direction; a chain lies along it.
    """
    mx, my = shape
    mu = T.mean(axis=0)
    _, s, Vt = np.linalg.svd(T - mu, full_matrices=False)
    piv = np.abs(Vt).argmax(axis=1)
    Vt = Vt * np.sign(Vt[np.arange(len(Vt)), piv])[:, None]
    c = 2.0 * s / np.sqrt(len(T))
    p1 = c[0] * Vt[0]
    p2 = c[1] * Vt[1] if len(s) > 1 else np.zeros_like(p1)
    if mx < my:
        pa, pb = p2, p1
    else:
        pa, pb = p1, p2
    a = np.linspace(-1.0, 1.0, mx) if mx > 1 else np.zeros(1)
    b = np.linspace(-1.0, 1.0, my) if my > 1 else np.zeros(1)
    return np.array([mu + aa * pa + bb * pb for aa in a for bb in b])


def _sq_dist(T: np.ndarray, TT: np.ndarray, W: np.ndarray) -> np.ndarray:
    return np.maximum(TT - 2.0 * T @ W.T + (W * W).sum(axis=1)[None, :], 0.0)


@dataclass(frozen=True)
class SOMResult:
    """A trained map: weights on a rectangular grid and the winner of every training row."""

    weights: np.ndarray        #: (n_neurons, d), row-major over the grid
    shape: tuple[int, int]
    bmu: np.ndarray            #: winner of each row, int (n,)
    quantization_error: float
    topographic_error: float


def batch_som(T: np.ndarray, shape: tuple[int, int], epochs: int = 30,
              sigma_end: float = 0.5) -> SOMResult:
    """Train a batch SOM on the rows of ``T`` (deterministic; see the module docstring)."""
    T = np.ascontiguousarray(T, dtype=float)
    if T.ndim != 2 or len(T) < 2 or not np.isfinite(T).all():
        raise ValueError("batch_som needs a finite 2-D training table with at least 2 rows")
    if epochs < 1:
        raise ValueError(f"epochs must be >= 1, got {epochs}")
    g = _grid(shape)
    n_neurons = len(g)
    W = pca_init(T, shape)
    G2 = ((g[:, None, :] - g[None, :, :]) ** 2).sum(axis=-1)
    s0 = max(max(shape) / 2.0, sigma_end)
    TT = (T * T).sum(axis=1)[:, None]
    for e in range(epochs):
        sig = s0 * (sigma_end / s0) ** (e / max(epochs - 1, 1))
        bmu = _sq_dist(T, TT, W).argmin(axis=1)
        H = np.exp(-G2 / (2.0 * sig * sig))
        S = np.zeros_like(W)
        np.add.at(S, bmu, T)
        counts = np.bincount(bmu, minlength=n_neurons).astype(float)
        den = H @ counts
        W = (H @ S) / np.maximum(den, 1e-300)[:, None]
    D = _sq_dist(T, TT, W)
    order = np.argsort(D, axis=1)[:, :2]
    bmu = order[:, 0]
    qe = float(np.sqrt(D[np.arange(len(T)), bmu]).mean())
    te = topographic_error(g, order) if n_neurons > 1 else 0.0
    return SOMResult(weights=W, shape=tuple(shape), bmu=bmu, quantization_error=qe,
                     topographic_error=te)


def topographic_error(grid: np.ndarray, first_two: np.ndarray) -> float:
    """Fraction of rows whose two best-matching units are not 8-neighbours on the grid."""
    d = np.abs(grid[first_two[:, 0]] - grid[first_two[:, 1]]).max(axis=1)
    return float((d > 1.0).mean())


def quantization_error(T: np.ndarray, W: np.ndarray) -> float:
    """``mean_i min_j ||τ_i − w_j||`` (the quantity MiniSom's ``quantization_error`` reports)."""
    T = np.asarray(T, dtype=float)
    D = _sq_dist(T, (T * T).sum(axis=1)[:, None], W)
    return float(np.sqrt(D.min(axis=1)).mean())


def select_per_neuron(T: np.ndarray, som: SOMResult, score: np.ndarray,
                      rule: str = "maxvar") -> np.ndarray:
    """One sample index per non-empty neuron, sorted ascending.

    ``rule='prototype'``: ``i* = argmin_{i∈M_c} ||τ_i − w_c||``; ``rule='maxvar'``:
    ``i* = argmax_{i∈M_c} score_i`` (ties broken by the lowest index).
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    n = len(T)
    if rule == "prototype":
        key = np.sqrt(((T - som.weights[som.bmu]) ** 2).sum(axis=1))
    else:
        key = -np.asarray(score, dtype=float)
    # within each neuron, the smallest key (then the smallest index) wins
    order = np.lexsort((np.arange(n), key, som.bmu))
    first = np.ones(n, dtype=bool)
    first[1:] = som.bmu[order][1:] != som.bmu[order][:-1]
    return np.sort(order[first]).astype(np.int64)
