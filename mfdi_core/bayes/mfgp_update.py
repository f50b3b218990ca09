"""Incremental conditioning of the AR1 multifidelity GP at fixed θ (its ``update`` method).

Incremental conditioning at fixed θ **and fixed output standardisation** (m_l, s of the
last fit): appending B observations with cross-covariance k_new = K(X, X_new) (N × B) and
K_nn = K(X_new, X_new) + Σ_ε,new + jitter·I extends the lower factor without refactorising
(block Cholesky; Golub & Van Loan 2013, *Matrix Computations* §4.2; GPML §A.3)::

    C = L⁻¹ k_new,   D = chol(K_nn − CᵀC),   L' = [[L, 0], [Cᵀ, D]],   α' = L'⁻ᵀ L'⁻¹ ỹ'

O(N² B) instead of O(N³); ``update`` returns exactly the posterior a fresh Cholesky of the
enlarged matrix gives (tested to 1e-8).

A point set whose posterior the model keeps (``sampled_posterior``) is updated by a rank-B
step instead of being recomputed (:meth:`BlockCholeskyUpdate._updated_cache`).
"""
from __future__ import annotations

from typing import Self

import numpy as np
from scipy.linalg import LinAlgError, cholesky, solve_triangular

from mfdi_core.bayes.kernels import chol_solve, tri_solve
from mfdi_core.bayes.posterior_cache import FACTOR_VERSIONS, PosteriorCache, concat_caches


class BlockCholeskyUpdate:
    """The ``update`` of :class:`~mfdi_core.bayes.mfgp.AR1MFGP` (a mixin: it works on the
    factor, data and hyperparameters that class keeps)."""

    def update(self, x_new: np.ndarray, levels_new: np.ndarray, y_new: np.ndarray) -> Self:
        """Append observations in place with θ and the output standardisation held fixed.

        Block Cholesky extension (module docstring): ``C = L⁻¹ k_new``,
        ``D = chol(K_nn − CᵀC)``, ``L' = [[L, 0], [Cᵀ, D]]``; cost O(N² B). The new diagonal
        carries the same jitter as the current factor. If ``K_nn − CᵀC`` is not numerically
        positive definite (e.g. an exact duplicate of a noise-free point), the factor is
        recomputed from scratch with the jitter escalation of
        :func:`~mfdi_core.bayes.kernels.robust_cholesky`.
        """
        x_new = np.atleast_2d(np.asarray(x_new, float))
        lev_new = np.asarray(levels_new, int).ravel()
        y_new = np.asarray(y_new, float).ravel()
        if not (x_new.shape[0] == lev_new.shape[0] == y_new.shape[0]):
            raise ValueError(f"x, levels, y must have the same length: {x_new.shape}, "
                             f"{lev_new.shape}, {y_new.shape}")
        if x_new.shape[0] == 0:
            return self
        if x_new.shape[1] != self._d:
            raise ValueError(f"expected points of dimension {self._d}, got {x_new.shape}")
        if np.any(lev_new < 0) or np.any(lev_new >= self.n_levels):
            raise ValueError(f"levels must be in 0..{self.n_levels - 1}")
        if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(y_new))):
            raise ValueError("AR1MFGP.update: non-finite data")
        u_new = self.scaling.to_unit(x_new)
        ytil_new = (y_new - self.level_means[lev_new]) / self.y_scale
        n, b = self._u.shape[0], u_new.shape[0]
        k_new = self._joint_k(self._ell, self._var, self._rho, self._lev, self._u, lev_new, u_new)
        k_nn = self._joint_k(self._ell, self._var, self._rho, lev_new, u_new, lev_new, u_new)
        k_nn[np.diag_indices(b)] += self._nv[lev_new] + self.jitter
        c = tri_solve(self._chol, k_new)                                   # (N, B)
        self._x = np.vstack([self._x, x_new])
        self._lev = np.concatenate([self._lev, lev_new])
        self._y = np.concatenate([self._y, y_new])
        self._u = np.vstack([self._u, u_new])
        self._ytil = np.concatenate([self._ytil, ytil_new])
        self._p = self._ptable[:, self._lev]
        self._d2f = None
        try:
            dfac = cholesky(k_nn - c.T @ c, lower=True, check_finite=True)
            ok = bool(np.all(np.diag(dfac) > 1e-12 * np.sqrt(np.max(np.diag(k_nn)))))
        except (LinAlgError, ValueError):
            ok = False
        if not ok:
            self._factorise()
            return self
        beta_new = solve_triangular(dfac, ytil_new - c.T @ self._beta, lower=True,
                                    check_finite=False)
        sampled = getattr(self, "_sampled", None)
        if sampled is not None and sampled[0] == self._version:
            sampled = self._updated_cache(sampled[1], sampled[2], lev_new, u_new, c, dfac,
                                         beta_new)
        low = np.zeros((n + b, n + b))
        low[:n, :n] = self._chol
        low[n:, :n] = c.T
        low[n:, n:] = dfac
        self._chol = low
        self._beta = np.concatenate([self._beta, beta_new])
        self._alpha = chol_solve(low, self._ytil)
        self._version = next(FACTOR_VERSIONS)
        if sampled is not None:
            xs, cache = sampled
            fresh = ~np.any(np.all(x_new[:, None, :] == xs[None, :, :], axis=2), axis=1)
            x_add = np.unique(x_new[fresh], axis=0)
            if len(x_add):
                xs = np.vstack([xs, x_add])
                cache = concat_caches(cache, self.precompute(x_add))
            self._sampled = (self._version, xs, cache)
        return self


    def _updated_cache(self, xs: np.ndarray, cache: PosteriorCache, lev_new: np.ndarray,
                      u_new: np.ndarray, c: np.ndarray, dfac: np.ndarray, beta_new: np.ndarray
                      ) -> tuple[np.ndarray, PosteriorCache]:
        """Rank-B update of a point set's posterior for the block extension of the factor.

        With v' = L'⁻¹ k' = [v; w], w_l = D⁻¹ (k((E,l), new)ᵀ − Cᵀ v_l) and β' = L'⁻¹ ỹ'
        = [β; β_n], β_n = D⁻¹ (ỹ_n − Cᵀ β) (standardised units)::

            μ_l' = μ_l + s w_lᵀ β_n,   s_l'² = s_l² − s² Σ w_l²,   cov_lL' = cov_lL − s² Σ w_l w_L

        — O(N m B) instead of the O(N² m) of a fresh :meth:`precompute`.
        """
        s = self.y_scale
        m = cache.u.shape[0]
        w = np.empty((self.n_levels, u_new.shape[0], m))
        for lv in range(self.n_levels):
            kn = self._joint_k(self._ell, self._var, self._rho, lev_new, u_new,
                               np.full(m, lv), cache.u)                      # (B, m)
            w[lv] = solve_triangular(dfac, kn - c.T @ cache.v[lv], lower=True,
                                     check_finite=False)
        top = self.n_levels - 1
        mean = cache.mean + s * np.einsum("lbm,b->lm", w, beta_new)
        var = np.maximum(cache.var - s**2 * np.sum(w**2, axis=1), 0.0)
        cov_top = cache.cov_top - s**2 * np.sum(w * w[top][None], axis=1)
        return xs, PosteriorCache(u=cache.u, mean=mean, var=var, cov_top=cov_top,
                                  v=np.concatenate([cache.v, w], axis=1))
