"""Acquisition functions for minimisation: EI, MFEI (Huang et al. 2006), NM-MFEI, EGO.

All functions work on a :class:`~mfdi_core.bayes.posterior_cache.PosteriorCache` (posterior of a
fixed point set at every level), so one posterior evaluation feeds every level and every factor.

Expected improvement (Jones, Schonlau & Welch 1998, JGO 13:455; minimisation)::

    EI(x) = (y_best − μ(x)) Φ(u) + s(x) φ(u),   u = (y_best − μ(x)) / s(x)

Seed paper eq. 14 prints ``σ (I Φ(I)) + N(I; 0, 1)``; the bracket is misplaced — the correct form,
used here, is ``σ · (I Φ(I) + φ(I))``. Where s → 0, EI → max(y_best − μ, 0).

Multifidelity EI (seed eqs 13, 15–17; docs/mfbo.md §2.2)::

    MFEI(x, l) = EI_L(x) · α1(x, l) · α2(x, l) · α3(l)
    α1 = |cov_post[f_l(x), f_L(x)]| / (s_l(x) s_L(x))  clipped to [0, 1], α1(x, L) = 1
    α2 = 1 − σ_{ε,l} / sqrt(s_l²(x) + σ_{ε,l}²)        (≡ 1 when σ_ε = 0; jitter never enters)
    α3 = λ_L / λ_l                                     (cost ratio, α3(L) = 1)

EI_L uses the *effective best solution* (Huang, Allen, Notz & Zeng 2006, JGO 34:441)::

    x** = argmin_{x ∈ all sampled x, any level} μ_L(x) + c s_L(x),  c = 1,   y** = μ_L(x**)

— the top-level posterior mean, never the pooled minimum of observations (Emukit #468;
pitfall 1 of docs/mfbo.md §3.6).

Non-myopic MFEI (seed eqs 18–20; Di Fiore & Mainini 2024; docs/mfbo.md §1.2) — two-step lookahead::

    U(x1, l1) = MFEI_z(x1, l1) + E_ω[ max_{x2, l2} MFEI_{z+1}(x2, l2 | y1(ω)) ]
    y1 = μ_{l1}(x1) + sqrt(s²_{l1}(x1) + σ²_{ε,l1}) ω,   ω ~ N(0, 1)

The fantasy keeps θ fixed; with v = (x1, l1), Σ = Σ_z(·, v), S_v² = s²_{l1}(x1) + σ²_{ε,l1}::

    μ_{z+1}(x, l)  = μ_z(x, l) + Σ((x,l), v) / S_v · ω          (linear in ω: rank-1 mean shift)
    s²_{z+1}(x, l) = s²_z(x, l) − Σ((x,l), v)² / S_v²           (independent of ω)
    cov_{z+1}(l,L) = cov_z(l,L) − Σ((x,l), v) Σ((x,L), v) / S_v²

The expectation uses an ``n_nodes``-point Gauss–Hermite rule in ω [A] (deterministic, exact for
the scalar Gaussian up to the smoothness of the inner max; 10 nodes by default); the inner max
runs over a fixed candidate set shared by all fantasies (common random numbers, [A]); the
incumbent y** is recomputed inside every fantasy over the sampled points plus x1
(docs/mfbo.md §1.2 [A]).
With L = 1 and noise-free data this is exactly the two-step EI of Wu & Frazier (2019) with the
fantasy value included in the stage-2 incumbent (tested).
"""
from __future__ import annotations

import numpy as np
from numpy.polynomial.hermite_e import hermegauss
from scipy.special import ndtr

from mfdi_core.bayes.mfgp import AR1MFGP
from mfdi_core.bayes.posterior_cache import PosteriorCache, concat_caches

#: Risk-aversion constant c of the effective best solution (Huang 2006; mfpml, mlr3mbo) [C].
RISK_AVERSION = 1.0
_TINY = 1e-300
_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def expected_improvement(mean: np.ndarray, var: np.ndarray, best: float | np.ndarray) -> np.ndarray:
    """EI for minimisation (see module docstring); broadcasts over its arguments."""
    mean = np.asarray(mean, float)
    s = np.sqrt(np.maximum(np.asarray(var, float), 0.0))
    imp = best - mean
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(s > 0, imp / np.where(s > 0, s, 1.0), 0.0)
        # Φ by scipy.special.ndtr, φ(u) = exp(−u²/2)/√(2π): the same values as scipy.stats.norm
        # without its per-call overhead
        ei = np.where(s > 1e-12 * (np.abs(imp) + 1.0),
                      imp * ndtr(u) + s * (_INV_SQRT_2PI * np.exp(-0.5 * u * u)),
                      np.maximum(imp, 0.0))
    return np.maximum(ei, 0.0)


def sampled_posterior(model: AR1MFGP) -> tuple[np.ndarray, PosteriorCache]:
    """The distinct sampled points (any level) and their posterior (kept by the model)."""
    return model.sampled_posterior()


def effective_best(model: AR1MFGP, c: float = RISK_AVERSION) -> tuple[np.ndarray, float]:
    """Huang's effective best: x** = argmin over sampled x of μ_L + c s_L, y** = μ_L(x**).

    The posterior of the sampled set is kept by the model for its current factor (updated, not
    recomputed, by :meth:`AR1MFGP.update`; :func:`sampled_posterior`).
    """
    xs, cache = sampled_posterior(model)
    top = model.n_levels - 1
    q = cache.mean[top] + c * np.sqrt(cache.var[top])
    i = int(np.argmin(q))
    return xs[i].copy(), float(cache.mean[top, i])


def _subset_cache(a: PosteriorCache, keep: np.ndarray) -> PosteriorCache:
    return PosteriorCache(u=a.u[keep], mean=a.mean[:, keep], var=a.var[:, keep],
                          cov_top=a.cov_top[:, keep], v=a.v[:, :, keep])


def alpha1(cache: PosteriorCache, level: int) -> np.ndarray:
    """Posterior correlation between f_level and f_L at each point, clipped to [0, 1]."""
    top = cache.mean.shape[0] - 1
    if level == top:
        return np.ones(cache.mean.shape[1])
    den = np.sqrt(cache.var[level] * cache.var[top])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(den > 0, np.abs(cache.cov_top[level]) / np.where(den > 0, den, 1.0), 0.0)
    return np.clip(r, 0.0, 1.0)


def alpha2(var: np.ndarray, noise_std: float) -> np.ndarray:
    """1 − σ_ε / sqrt(s² + σ_ε²); identically 1 for σ_ε = 0, → 0 where s² → 0 if σ_ε > 0."""
    var = np.maximum(np.asarray(var, float), 0.0)
    if noise_std <= 0:
        return np.ones_like(var)
    return 1.0 - noise_std / np.sqrt(var + noise_std**2)


def alpha3(costs: np.ndarray, level: int) -> float:
    """Cost ratio λ_L / λ_level."""
    costs = np.asarray(costs, float)
    return float(costs[-1] / costs[level])


def level_factors(cache: PosteriorCache, costs: np.ndarray, alpha2_std: np.ndarray) -> np.ndarray:
    """α1·α2·α3 for every level and point, shape (L, m); ``alpha2_std`` = σ_ε per level."""
    L = cache.mean.shape[0]
    return np.stack([alpha1(cache, lv) * alpha2(cache.var[lv], float(alpha2_std[lv]))
                     * alpha3(costs, lv) for lv in range(L)])


def mfei(cache: PosteriorCache, y_best: float, costs: np.ndarray, alpha2_std: np.ndarray
         ) -> np.ndarray:
    """MFEI(x, l) for every level and point of the cache, shape (L, m).

    ``alpha2_std`` is the σ_ε used by α2 per level (the model's noise, or the loop's
    deterministic-simulator floor, see :mod:`mfdi_core.bayes.loop`).
    """
    top = cache.mean.shape[0] - 1
    ei = expected_improvement(cache.mean[top], cache.var[top], y_best)
    return ei[None, :] * level_factors(cache, costs, alpha2_std)


def gauss_hermite(n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights (summing to 1) of the probabilists' Gauss–Hermite rule for N(0, 1)."""
    x, w = hermegauss(int(n_nodes))
    return x, w / w.sum()


class NonMyopicMFEI:
    """Two-step lookahead MFEI U(x1, l1) for a fitted model (see module docstring).

    Parameters
    ----------
    model:
        Fitted :class:`AR1MFGP` (θ held fixed for every fantasy).
    inner:
        Candidate set ``(m, d)`` for the stage-2 maximisation (fixed: common random numbers).
    costs, noise_std:
        λ_l and σ_{ε,l} per level (σ_ε sets the fantasy spread S_v).
    alpha2_std:
        σ used by α2 (default: ``noise_std``).
    prune:
        Drop sampled points that cannot be the incumbent x** in any fantasy (exact; see
        ``__init__``). ``False`` keeps all of them (reference for the tests).
    min_first:
        Actions whose one-step MFEI is <= ``min_first`` score only that one-step value (guard
        against "useless first step, best second step" picks; None: the pure formula).
    nodes, weights:
        Quadrature in ω (default: 10-point Gauss–Hermite); pass N(0,1) samples with equal
        weights for plain Monte Carlo.
    """

    def __init__(self, model: AR1MFGP, inner: np.ndarray, costs: np.ndarray,
                 noise_std: np.ndarray, nodes: np.ndarray | None = None,
                 weights: np.ndarray | None = None, c: float = RISK_AVERSION,
                 alpha2_std: np.ndarray | None = None, min_first: float | None = None,
                 prune: bool = True) -> None:
        self.model = model
        self.min_first = min_first
        self.costs = np.asarray(costs, float)
        self.noise_std = np.asarray(noise_std, float)
        self.alpha2_std = self.noise_std if alpha2_std is None else np.asarray(alpha2_std, float)
        self.c = float(c)
        if nodes is None:
            nodes, weights = gauss_hermite(10)
        self.nodes = np.asarray(nodes, float)
        self.weights = (np.full(len(self.nodes), 1.0 / len(self.nodes)) if weights is None
                        else np.asarray(weights, float))
        self.inner = np.atleast_2d(np.asarray(inner, float))
        self.top = model.n_levels - 1
        xs_all, c_all = sampled_posterior(model)
        # Exact pruning of the per-fantasy incumbent set [A]: in a fantasy
        # |Δμ_L(x)| = |Σ((x,L),v)| |ω| / S_v <= s_L(x) |ω| (Cauchy–Schwarz, S_v >= s(v)) and
        # 0 <= s_{z+1} <= s_z, so q_{z+1}(x) = μ + c s lies in [μ − ω̄ s, μ + (ω̄ + c) s] with
        # ω̄ = max |ω_i|. A sampled x whose lower bound exceeds the smallest upper bound can
        # never be x** in any fantasy and is dropped; the result is unchanged.
        wmax = float(np.max(np.abs(self.nodes))) if len(self.nodes) else 0.0
        mu_s, sd_s = c_all.mean[self.top], np.sqrt(c_all.var[self.top])
        keep = mu_s - wmax * sd_s <= np.min(mu_s + (wmax + self.c) * sd_s)
        if not prune:
            keep = np.ones_like(keep)
        self.sampled = xs_all[keep]
        self._m_inner = self.inner.shape[0]
        self.cache = concat_caches(model.precompute(self.inner), _subset_cache(c_all, keep))
        xs, self.y_best = effective_best(model, self.c)

    def one_step(self, x1: np.ndarray, level1: int) -> np.ndarray:
        """MFEI_z(x1, level1) for a batch ``(B, d)``."""
        c1 = self.model.precompute(x1)
        return mfei(c1, self.y_best, self.costs, self.alpha2_std)[level1]

    def fantasy(self, x1: np.ndarray, level1: int) -> dict[str, np.ndarray]:
        """Fantasised posteriors on the inner ∪ sampled set for every node (for tests/analysis).

        Returns mean (L, m, B, N), var (L, m, B), cov_top (L, m, B), y (B, N) fantasy values.
        """
        c1 = self.model.precompute(x1)
        sigma, var_v = self.model.fantasy_cov(self.cache, x1, level1)
        sv2 = np.maximum(var_v + self.noise_std[level1] ** 2, 1e-300)
        sv = np.sqrt(sv2)
        w = self.nodes
        mean = self.cache.mean[:, :, None, None] + (sigma / sv)[..., None] * w
        var = np.maximum(self.cache.var[:, :, None] - sigma**2 / sv2, 0.0)
        cov_top = self.cache.cov_top[:, :, None] - sigma * sigma[self.top][None] / sv2
        y = c1.mean[level1][:, None] + sv[:, None] * w[None, :]
        return {"mean": mean, "var": var, "cov_top": cov_top, "y": y, "sigma": sigma,
                "sv": sv, "x1_cache": c1}

    def __call__(self, x1: np.ndarray, level1: int) -> np.ndarray:
        """U(x1_b, level1) for a batch ``(B, d)`` → ``(B,)``."""
        x1 = np.atleast_2d(np.asarray(x1, float))
        top, m = self.top, self._m_inner
        c1 = self.model.precompute(x1)
        first = mfei(c1, self.y_best, self.costs, self.alpha2_std)[level1]       # (B,)
        sigma, var_v = self.model.fantasy_cov(self.cache, x1, level1, c1)       # (L, M, B)
        sv2 = np.maximum(var_v + self.noise_std[level1] ** 2, 1e-300)            # (B,)
        sv = np.sqrt(sv2)
        w = self.nodes                                                           # (N,)
        # top-level fantasy mean (M, B, N) and ω-independent variance (M, B)
        mu_top = self.cache.mean[top][:, None, None] + (sigma[top] / sv)[..., None] * w
        var_top = np.maximum(self.cache.var[top][:, None] - sigma[top] ** 2 / sv2, 0.0)
        # x1 itself at the top level: Σ((x1, L), v) = cov_z(f_L(x1), f_l1(x1))
        s_x1 = c1.cov_top[level1]
        mu_x1 = c1.mean[top][:, None] + (s_x1 / sv)[:, None] * w                 # (B, N)
        var_x1 = np.maximum(c1.var[top] - s_x1**2 / sv2, 0.0)                    # (B,)
        # per-fantasy effective best over sampled points ∪ {x1}
        q_s = mu_top[m:] + self.c * np.sqrt(var_top[m:])[..., None]              # (S, B, N)
        q_x = mu_x1 + self.c * np.sqrt(var_x1)[:, None]                          # (B, N)
        i_s = np.argmin(q_s, axis=0)                                             # (B, N)
        q_s_min = np.take_along_axis(q_s, i_s[None], axis=0)[0]
        mu_s_at = np.take_along_axis(mu_top[m:], i_s[None], axis=0)[0]
        y_best = np.where(q_x < q_s_min, mu_x1, mu_s_at)                         # (B, N)
        # ω-independent level factors on the inner set, reduced by max over levels
        L = self.model.n_levels
        fac = np.empty((L, m, x1.shape[0]))
        for lv in range(L):
            var_l = np.maximum(self.cache.var[lv][:m, None] - sigma[lv][:m] ** 2 / sv2, 0.0)
            if lv == top:
                a1 = np.ones_like(var_l)
            else:
                cov = self.cache.cov_top[lv][:m, None] - sigma[lv][:m] * sigma[top][:m] / sv2
                den = np.sqrt(var_l * var_top[:m])
                with np.errstate(divide="ignore", invalid="ignore"):
                    a1 = np.clip(np.where(den > 0, np.abs(cov) / np.where(den > 0, den, 1.0),
                                          0.0), 0.0, 1.0)
            fac[lv] = a1 * alpha2(var_l, float(self.alpha2_std[lv])) * alpha3(self.costs, lv)
        best_fac = fac.max(axis=0)                                               # (m, B)
        ei2 = expected_improvement(mu_top[:m], var_top[:m][..., None], y_best[None])  # (m,B,N)
        second = np.max(ei2 * best_fac[..., None], axis=0)                       # (B, N)
        total = first + second @ self.weights
        # eligibility guard [A]: an action with (almost) no immediate reward — e.g. re-sampling a
        # point the model already knows — leaves the stage-2 maximum untouched and would score
        # max MFEI_z for free; such actions only get their immediate reward.
        if self.min_first is None:
            return total
        return np.where(first > self.min_first, total, first)
