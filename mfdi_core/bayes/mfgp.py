"""Autoregressive (AR1, Kennedy & O'Hagan 2000) multifidelity GP for L >= 1 levels, as one joint GP.

Model (seed paper eqs 9–12; levels l = 1..L here indexed 0..L-1)::

    f_1(x) = γ_1(x),                 f_l(x) = ρ_{l-1} f_{l-1}(x) + γ_l(x),   l = 2..L
    γ_j ~ GP(0, k_j),  k_j = σ_j² exp(-½ Σ_d (x_d - x'_d)² / ℓ_{j,d}²)  (independent, ARD SE)

hence, with P(j, l) = Π_{i=j}^{l-1} ρ_i (empty product = 1), the joint prior covariance is::

    cov[f_l(x), f_m(x')] = Σ_{j <= min(l, m)} P(j, l) P(j, m) k_j(x, x')

which is the block matrix of eq. 12 written for any L. Observations at level l carry noise
σ_{ε,l} (default 0: deterministic simulators; only the numerical jitter of
:mod:`mfdi_core.bayes.kernels` is added and it is never reported as noise).

Posterior (eqs 10–11) with K the joint covariance of all N observations::

    μ_l(x)         = m_l + s · k_{(x,l)}ᵀ (K + Σ_ε)⁻¹ ỹ
    σ²_l(x)        = s² · (k((x,l),(x,l)) − k_{(x,l)}ᵀ (K + Σ_ε)⁻¹ k_{(x,l)})
    cov_lL(x)      = s² · (k((x,l),(x,L)) − k_{(x,l)}ᵀ (K + Σ_ε)⁻¹ k_{(x,L)})   (needed by α1)

Output scaling [A]: per-level mean m_l (mean of that level's data) and one common scale s (pooled
std of the residuals y − m_l), so ρ keeps its meaning across levels.

Hyperparameters θ = (log ℓ_j, log σ_j for every level, ρ_1..ρ_{L-1}[, log σ̃_{ε,j}]) are fitted
**jointly** by maximum likelihood (docs/mfbo.md §3.6 item 5: joint, cost O((Σ n_l)³); designs need
not be nested, item 4) with multi-start L-BFGS-B and the analytic gradient

    ∂K/∂ log ℓ_{j,d} = (p_j p_jᵀ) ∘ K_j ∘ Δ²_d / ℓ²_{j,d},   ∂K/∂ log σ_j = 2 (p_j p_jᵀ) ∘ K_j,
    ∂K/∂ρ_i = Σ_j (∂p_j p_jᵀ + p_j ∂p_jᵀ) ∘ K_j,

where p_j(n) = P(j, l_n) if j <= l_n else 0. With L = 1 the model is exactly
:class:`mfdi_core.bayes.gp.GaussianProcess` (tested).

Incremental conditioning at fixed θ (:meth:`AR1MFGP.update`) is the block Cholesky extension
of :mod:`mfdi_core.bayes.mfgp_update`; θ is re-estimated only by ``fit`` (on a schedule chosen
by the loop, :mod:`mfdi_core.bayes.refit_schedule`).

Fantasy updates (NM-MFEI, seed eqs 19–20, docs/mfbo.md §1.2) keep θ fixed and use the Cholesky
factor: for a candidate v = (x1, l1), the posterior cross-covariance Σ((x,l), v) with any point
follows in O(N) per point from the cached ``L⁻¹ k_*`` (see :meth:`AR1MFGP.fantasy_cov`).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from mfdi_core.bayes.gp import (
    LOG_LENGTHSCALE_BOUNDS,
    LOG_NOISE_BOUNDS,
    LOG_SIGNAL_BOUNDS,
    Scaling,
    multistart_lbfgsb,
)
from mfdi_core.bayes.kernels import (
    BASE_JITTER,
    chol_solve,
    robust_cholesky,
    se_ard,
    sq_dists,
    tri_solve,
)
from mfdi_core.bayes.mfgp_update import BlockCholeskyUpdate
from mfdi_core.bayes.posterior_cache import FACTOR_VERSIONS, PosteriorCache

#: Bounds of the AR1 scale factors ρ [A].
RHO_BOUNDS = (-5.0, 5.0)


class AR1MFGP(BlockCholeskyUpdate):
    """Joint AR1 multifidelity GP (see module docstring). Levels are 0 (lowest) .. L-1 (highest)."""

    def __init__(self, n_levels: int, noise_std: float | np.ndarray = 0.0, fit_noise: bool = False,
                 bounds: np.ndarray | None = None, n_restarts: int = 3, seed: int | None = 0,
                 jitter: float = BASE_JITTER) -> None:
        if int(n_levels) < 1:
            raise ValueError(f"n_levels must be >= 1, got {n_levels}")
        self.n_levels = int(n_levels)
        ns = np.broadcast_to(np.asarray(noise_std, float), (self.n_levels,)).copy()
        if np.any(ns < 0) or not np.all(np.isfinite(ns)):
            raise ValueError(f"noise_std must be finite and >= 0, got {noise_std}")
        self.noise_std = ns
        self.fit_noise = bool(fit_noise)
        self._bounds = bounds
        self.n_restarts = int(n_restarts)
        self.rng = np.random.default_rng(seed)
        self.base_jitter = float(jitter)
        self.theta: np.ndarray | None = None

    # ------------------------------------------------------------------ parameter layout
    def _n_theta(self) -> int:
        L, d = self.n_levels, self._d
        return L * (d + 1) + (L - 1) + (L if self.fit_noise else 0)

    def _unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return (lengthscales (L,d), variances (L,), rho (L-1,), noise variances (L,)), scaled."""
        L, d = self.n_levels, self._d
        base = theta[: L * (d + 1)].reshape(L, d + 1)
        ell = np.exp(base[:, :d])
        var = np.exp(2.0 * base[:, d])
        rho = np.asarray(theta[L * (d + 1): L * (d + 1) + L - 1], float)
        if self.fit_noise:
            nv = np.exp(2.0 * theta[L * (d + 1) + L - 1:])
        else:
            nv = (self.noise_std / self.y_scale) ** 2
        return ell, var, rho, nv

    def _bounds_list(self) -> list[tuple[float, float]]:
        b: list[tuple[float, float]] = []
        for _ in range(self.n_levels):
            b += [LOG_LENGTHSCALE_BOUNDS] * self._d + [LOG_SIGNAL_BOUNDS]
        b += [RHO_BOUNDS] * (self.n_levels - 1)
        if self.fit_noise:
            b += [LOG_NOISE_BOUNDS] * self.n_levels
        return b

    def _random_start(self) -> np.ndarray:
        L, d = self.n_levels, self._d
        parts = []
        for j in range(L):
            sig = self.rng.uniform(0.5, 2.0) if j == 0 else self.rng.uniform(0.05, 0.5)
            parts += [np.log(self.rng.uniform(0.1, 1.0, d)), [np.log(sig)]]
        parts.append(self.rng.uniform(0.5, 1.5, L - 1))
        if self.fit_noise:
            parts.append(np.full(L, np.log(1e-2)))
        return np.concatenate(parts)

    @staticmethod
    def _pcoef(rho: np.ndarray, j: int, lv: int) -> float:
        """P(j, l) = Π_{i=j}^{l-1} ρ_i for j <= l, else 0."""
        if j > lv:
            return 0.0
        return float(np.prod(rho[j:lv]))

    def _coef_matrix(self, rho: np.ndarray, levels: np.ndarray) -> np.ndarray:
        """p[j, n] = P(j, levels[n]), shape (L, n)."""
        L = self.n_levels
        table = np.array([[self._pcoef(rho, j, lv) for lv in range(L)] for j in range(L)])
        return table[:, levels]

    # ------------------------------------------------------------------ likelihood
    def _joint_k(self, ell, var, rho, levels_a, ua, levels_b, ub) -> np.ndarray:
        pa = self._coef_matrix(rho, levels_a)
        pb = self._coef_matrix(rho, levels_b)
        k = np.zeros((ua.shape[0], ub.shape[0]))
        for j in range(self.n_levels):
            k += np.outer(pa[j], pb[j]) * se_ard(ua, ub, ell[j], var[j])
        return k

    def neg_log_marginal_likelihood(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """Negative log marginal likelihood of the standardised joint data, with gradient."""
        u, y, lev = self._u, self._ytil, self._lev
        n, d = u.shape
        L = self.n_levels
        ell, var, rho, nv = self._unpack(theta)
        p = self._coef_matrix(rho, lev)
        d2f = self._sqdist_flat()
        kjs = [se_ard(u, u, ell[j], var[j]) for j in range(L)]
        k = kjs[0] * np.outer(p[0], p[0])
        for j in range(1, L):
            k += kjs[j] * np.outer(p[j], p[j])
        k[np.diag_indices(n)] += nv[lev]
        try:
            low, _ = robust_cholesky(k, self.base_jitter)
        except np.linalg.LinAlgError:
            return 1e25, np.zeros_like(theta)
        alpha = chol_solve(low, y)
        nll = 0.5 * y @ alpha + np.sum(np.log(np.diag(low))) + 0.5 * n * np.log(2 * np.pi)
        w = _inverse_from_factor(low) - np.outer(alpha, alpha)
        grad = np.zeros_like(theta)
        wks = [w * kj for kj in kjs]          # W ∘ K_j (symmetric)
        for j in range(L):
            m = wks[j] * np.outer(p[j], p[j])
            off = j * (d + 1)
            grad[off: off + d] = 0.5 * (m.reshape(-1) @ d2f) / ell[j] ** 2
            grad[off + d] = np.sum(m)
        base = L * (d + 1)
        for i in range(L - 1):
            # dp_j(n)/dρ_i = Π_{k=j..l_n-1, k != i} ρ_k  when j <= i < l_n;
            # ½ Σ W ∘ (dp p_jᵀ + p_j dpᵀ) ∘ K_j = dpᵀ (W ∘ K_j) p_j  (W, K_j symmetric)
            r = rho.copy()
            r[i] = 1.0
            gi = 0.0
            for j in range(i + 1):
                row = np.array([self._pcoef(r, j, lv) if lv > i else 0.0 for lv in range(L)])
                dp = row[lev]
                gi += float(dp @ (wks[j] @ p[j]))
            grad[base + i] = gi
        if self.fit_noise:
            wd = np.diag(w)
            for j in range(L):
                grad[base + L - 1 + j] = np.sum(wd[lev == j]) * nv[j]
        return float(nll), grad

    # ------------------------------------------------------------------ fit
    def fit(self, x: np.ndarray, levels: np.ndarray, y: np.ndarray, theta: np.ndarray | None = None,
            warm_start: np.ndarray | None = None, optimize: bool = True,
            n_restarts: int | None = None, maxiter: int = 200) -> AR1MFGP:
        """Condition on ``(x, level, y)``; θ by MLE unless given (``theta``) or ``optimize=False``.

        ``warm_start`` (e.g. the previous iteration's θ) is tried first; ``n_restarts`` random
        starts are added (default: the constructor's value).
        """
        x = np.atleast_2d(np.asarray(x, float))
        lev = np.asarray(levels, int).ravel()
        y = np.asarray(y, float).ravel()
        if not (x.shape[0] == lev.shape[0] == y.shape[0]) or x.shape[0] < 1:
            raise ValueError(f"x, levels, y must have the same length >= 1: {x.shape}, "
                             f"{lev.shape}, {y.shape}")
        if np.any(lev < 0) or np.any(lev >= self.n_levels):
            raise ValueError(f"levels must be in 0..{self.n_levels - 1}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("AR1MFGP.fit: non-finite training data")
        self._d = x.shape[1]
        self.scaling = Scaling.from_bounds(self._bounds, self._d)
        self._x, self._lev, self._y = x, lev, y
        self._u = self.scaling.to_unit(x)
        pooled = float(np.mean(y))
        self.level_means = np.array([float(np.mean(y[lev == j])) if np.any(lev == j) else pooled
                                     for j in range(self.n_levels)])
        resid = y - self.level_means[lev]
        sd = float(np.std(resid)) if len(y) > 1 else 0.0
        self.y_scale = sd if sd > 1e-12 else 1.0
        self._ytil = resid / self.y_scale
        self._d2f = None
        if theta is not None:
            self.theta = np.asarray(theta, float)
            if self.theta.shape != (self._n_theta(),):
                raise ValueError(f"theta must have {self._n_theta()} entries")
        elif optimize:
            nr = self.n_restarts if n_restarts is None else int(n_restarts)
            starts = []
            if warm_start is not None and np.shape(warm_start) == (self._n_theta(),):
                starts.append(np.asarray(warm_start, float))
            starts += [self._random_start() for _ in range(max(0, nr))]
            if not starts:
                starts = [self._random_start()]
            self.theta, _ = multistart_lbfgsb(self.neg_log_marginal_likelihood, starts,
                                              self._bounds_list(), maxiter=maxiter)
        elif self.theta is None or self.theta.shape != (self._n_theta(),):
            self.theta = self._random_start()
        self._factorise()
        return self

    def _factorise(self) -> None:
        self._version = next(FACTOR_VERSIONS)
        ell, var, rho, nv = self._unpack(self.theta)
        self._ell, self._var, self._rho, self._nv = ell, var, rho, nv
        self._p = self._coef_matrix(rho, self._lev)
        k = self._joint_k(ell, var, rho, self._lev, self._u, self._lev, self._u)
        self._chol, self.jitter = robust_cholesky(k + np.diag(nv[self._lev]), self.base_jitter)
        self._alpha = chol_solve(self._chol, self._ytil)
        self._beta = tri_solve(self._chol, self._ytil)
        L = self.n_levels
        self._ptable = np.array([[self._pcoef(rho, j, lv) for lv in range(L)] for j in range(L)])

    def condition(self, x_new: np.ndarray, levels_new: np.ndarray, y_new: np.ndarray) -> AR1MFGP:
        """Return a copy conditioned on extra data with θ **and output scaling held fixed**.

        Used for batch (Kriging-believer) fantasies and for conditioning tests; real data
        should go through :meth:`fit` (docs/mfbo.md §3.6 item 6: refit θ only on real data).
        """
        new = object.__new__(AR1MFGP)
        new.__dict__.update(self.__dict__)
        x_new = np.atleast_2d(np.asarray(x_new, float))
        lev_new = np.asarray(levels_new, int).ravel()
        y_new = np.asarray(y_new, float).ravel()
        new._x = np.vstack([self._x, x_new])
        new._lev = np.concatenate([self._lev, lev_new])
        new._y = np.concatenate([self._y, y_new])
        new._u = new.scaling.to_unit(new._x)
        new._ytil = (new._y - new.level_means[new._lev]) / new.y_scale
        new._d2f = None
        new._factorise()
        return new

    def refactorise(self) -> AR1MFGP:
        """Fresh Cholesky factor of the current data at the current θ (reference for ``update``)."""
        self._factorise()
        return self

    def sampled_posterior(self) -> tuple[np.ndarray, PosteriorCache]:
        """The distinct training inputs (any level) and their posterior cache.

        Kept current by :meth:`update` (rank-B update plus the new points), recomputed after
        a fit; used for Huang's effective best and the NM-MFEI incumbent.
        """
        hit = getattr(self, "_sampled", None)
        if hit is not None and hit[0] == self._version:
            return hit[1], hit[2]
        xs = np.unique(self._x, axis=0)
        cache = self.precompute(xs)
        self._sampled = (self._version, xs, cache)
        return xs, cache

    def _sqdist_flat(self) -> np.ndarray:
        """Per-dimension squared distances of the training inputs, (N², d) (computed lazily)."""
        if self._d2f is None or self._d2f.shape[0] != self._u.shape[0] ** 2:
            self._d2f = sq_dists(self._u, self._u).reshape(-1, self._d)
        return self._d2f

    # ------------------------------------------------------------------ properties
    @property
    def rho(self) -> np.ndarray:
        """AR1 scale factors ρ_1..ρ_{L-1} (between standardised levels; common scale s)."""
        return self._rho.copy()

    @property
    def noise_variances(self) -> np.ndarray:
        """σ²_{ε,l} per level in output units (never includes the jitter)."""
        return self._nv * self.y_scale**2

    @property
    def version(self) -> int:
        """Unique id of the current factor (new on every fit/update; cache key)."""
        return int(self._version)

    @property
    def n_train(self) -> int:
        return int(self._x.shape[0])

    @property
    def train_x(self) -> np.ndarray:
        return self._x

    @property
    def train_levels(self) -> np.ndarray:
        return self._lev

    @property
    def train_y(self) -> np.ndarray:
        return self._y

    # ------------------------------------------------------------------ prediction
    def _kstar(self, u: np.ndarray, level: int) -> np.ndarray:
        """Standardised cross-covariance k((u, level), training), shape (m, N)."""
        return self._kstar_all(u, level)[level]

    def _kstar_all(self, u: np.ndarray, top: int | None = None) -> list[np.ndarray]:
        """k((u, l), training) for l = 0..top, each SE kernel k_j evaluated once."""
        top = self.n_levels - 1 if top is None else top
        kjp = [se_ard(u, self._u, self._ell[j], self._var[j]) * self._p[j]
               for j in range(top + 1)]
        out = []
        for lv in range(top + 1):
            k = self._ptable[0, lv] * kjp[0]
            for j in range(1, lv + 1):
                k = k + self._ptable[j, lv] * kjp[j]
            out.append(k)
        return out

    def _prior_cross(self, la: int, lb: int) -> float:
        """Standardised prior cov[f_la(x), f_lb(x)] at the same x."""
        return float(sum(self._ptable[j, la] * self._ptable[j, lb] * self._var[j]
                         for j in range(min(la, lb) + 1)))

    def precompute(self, x: np.ndarray) -> PosteriorCache:
        """Posterior mean/variance/cov-with-top at every level for a point set (original units)."""
        u = self.scaling.to_unit(np.atleast_2d(x))
        L, top = self.n_levels, self.n_levels - 1
        s = self.y_scale
        v = np.empty((L, self._u.shape[0], u.shape[0]))
        mean = np.empty((L, u.shape[0]))
        var = np.empty((L, u.shape[0]))
        kall = self._kstar_all(u)
        for lv in range(L):
            ks = kall[lv]
            mean[lv] = self.level_means[lv] + s * (ks @ self._alpha)
            v[lv] = tri_solve(self._chol, ks.T)
            var[lv] = np.maximum(self._prior_cross(lv, lv) - np.sum(v[lv] ** 2, axis=0), 0.0)
        cov_top = np.empty((L, u.shape[0]))
        for lv in range(L):
            cov_top[lv] = self._prior_cross(lv, top) - np.sum(v[lv] * v[top], axis=0)
        return PosteriorCache(u=u, mean=mean, var=var * s**2, cov_top=cov_top * s**2, v=v)

    def predict(self, x: np.ndarray, level: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance of f_level at ``x`` (default: top level)."""
        lv = self.n_levels - 1 if level is None else int(level)
        if not 0 <= lv < self.n_levels:
            raise ValueError(f"level must be in 0..{self.n_levels - 1}, got {level}")
        c = self.precompute(x)
        return c.mean[lv], c.var[lv]

    def posterior_cov(self, xa: np.ndarray, la: int, xb: np.ndarray, lb: int) -> np.ndarray:
        """Posterior covariance matrix cov[f_la(xa_i), f_lb(xb_j) | D] (original units)."""
        ua = self.scaling.to_unit(np.atleast_2d(xa))
        ub = self.scaling.to_unit(np.atleast_2d(xb))
        la_v = np.full(ua.shape[0], la)
        lb_v = np.full(ub.shape[0], lb)
        prior = self._joint_k(self._ell, self._var, self._rho, la_v, ua, lb_v, ub)
        va = tri_solve(self._chol, self._kstar(ua, la).T)
        vb = tri_solve(self._chol, self._kstar(ub, lb).T)
        return (prior - va.T @ vb) * self.y_scale**2

    def fantasy_cov(self, cache: PosteriorCache, x1: np.ndarray, level1: int,
                    x1_cache: PosteriorCache | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Posterior cross-covariances with candidate observations v_b = (x1_b, level1).

        Returns ``sigma`` of shape ``(L, m, B)`` with ``sigma[l, i, b] = Σ_z((E_i, l), v_b)`` and
        ``var_v`` of shape ``(B,)`` = s²_z(v_b) (latent, without noise), original units::

            c = L_K⁻¹ k_v,    Σ_z((x,l), v) = k((x,l), v) − (L_K⁻¹ k_{(x,l)})ᵀ c

        Cost O(N (m + N) B): no refactorisation (docs/mfbo.md §1.2). ``x1_cache`` (the
        :meth:`precompute` of ``x1``) supplies ``c`` and s²_z(v) when the caller has it already.
        """
        u1 = self.scaling.to_unit(np.atleast_2d(x1))
        if x1_cache is not None:
            c = x1_cache.v[level1]                         # (N, B) = L_K⁻¹ k_v
            var_v = x1_cache.var[level1] / self.y_scale**2
        else:
            kv = self._kstar(u1, level1)                   # (B, N)
            c = tri_solve(self._chol, kv.T)                # (N, B)
            var_v = np.maximum(self._prior_cross(level1, level1) - np.sum(c**2, axis=0), 0.0)
        L = self.n_levels
        kj_e = [se_ard(cache.u, u1, self._ell[j], self._var[j]) for j in range(L)]
        sigma = np.empty((L, cache.u.shape[0], u1.shape[0]))
        for lv in range(L):
            prior = np.zeros((cache.u.shape[0], u1.shape[0]))
            for j in range(min(lv, level1) + 1):
                prior += self._ptable[j, lv] * self._ptable[j, level1] * kj_e[j]
            sigma[lv] = prior - cache.v[lv].T @ c
        s2 = self.y_scale**2
        return sigma * s2, var_v * s2


def _inverse_from_factor(low: np.ndarray) -> np.ndarray:
    """(L Lᵀ)⁻¹ from the lower Cholesky factor (LAPACK ``dpotri``; ~3× cheaper than two
    triangular solves against the identity)."""
    inv, info = lapack.dpotri(low, lower=1)
    if info != 0:
        return chol_solve(low, np.eye(low.shape[0]))
    inv = np.tril(inv)
    return inv + np.tril(inv, -1).T
