"""Single-fidelity Gaussian-process regression on Cholesky factors (GPML Algorithm 2.1).

Why our own GP and not scikit-learn's: the multifidelity loop needs things a generic regressor
does not expose — the Cholesky factor for O(n²) rank-1 fantasy updates (NM-MFEI, docs/mfbo.md
§1.2), a noise term σ_ε kept apart from numerical jitter (α2, docs/mfbo.md §3.6 item 3),
warm-started hyperparameter fits between iterations, and the same code path as the AR1 model.
scikit-learn's ``GaussianProcessRegressor`` is used in the tests as an independent cross-check.

Model (inputs scaled to the unit box by ``bounds``, outputs standardised ``ỹ = (y − m)/s``)::

    ỹ ~ GP(0, k_SE-ARD),   y_obs = f + ε,  ε ~ N(0, σ_ε²)
    μ(x)  = m + s · k_*ᵀ (K + σ̃²I)⁻¹ ỹ                              (GPML eq. 2.25)
    σ²(x) = s² · (k(x,x) − k_*ᵀ (K + σ̃²I)⁻¹ k_*)                   (GPML eq. 2.26)
    log p(ỹ) = −½ ỹᵀα − Σ log L_ii − n/2 log 2π                     (GPML eq. 2.30)
    ∂ log p / ∂θ = ½ tr((ααᵀ − K⁻¹) ∂K/∂θ)                          (GPML eq. 5.9)

Hyperparameters θ = (log ℓ_1..ℓ_d, log σ_f[, log σ̃_ε]) by maximum likelihood with multi-start
L-BFGS-B (analytic gradient); ``fit(..., warm_start=θ_prev)`` adds the previous optimum as a start.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from mfdi_core.bayes.kernels import (
    BASE_JITTER,
    chol_solve,
    robust_cholesky,
    se_ard,
    sq_dists,
    tri_solve,
)

#: Bounds of the log-hyperparameters in scaled units [A] (inputs in [0,1], outputs standardised).
LOG_LENGTHSCALE_BOUNDS = (np.log(5e-3), np.log(1e2))
LOG_SIGNAL_BOUNDS = (np.log(1e-2), np.log(1e2))
LOG_NOISE_BOUNDS = (np.log(1e-6), np.log(1.0))


def multistart_lbfgsb(fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
                      starts: list[np.ndarray], bounds: list[tuple[float, float]],
                      maxiter: int = 200) -> tuple[np.ndarray, float]:
    """Minimise ``fun`` (value, gradient) from every start with L-BFGS-B; return the best (θ, f).

    Starts that fail numerically are skipped; if all fail the first start is returned with +inf.
    """
    best_x, best_f = np.asarray(starts[0], float), np.inf
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    for x0 in starts:
        x0 = np.clip(np.asarray(x0, float), lo, hi)
        try:
            res = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                           options={"maxiter": maxiter})
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            continue
        if np.isfinite(res.fun) and res.fun < best_f:
            best_x, best_f = np.asarray(res.x, float), float(res.fun)
    return best_x, best_f


@dataclass
class Scaling:
    """Affine input scaling to the unit box: ``u = (x − lo) / (hi − lo)``."""

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def from_bounds(cls, bounds: np.ndarray | None, d: int) -> Scaling:
        if bounds is None:
            return cls(np.zeros(d), np.ones(d))
        b = np.asarray(bounds, float)
        if b.shape != (d, 2) or np.any(b[:, 1] <= b[:, 0]):
            raise ValueError(f"bounds must have shape ({d}, 2) with lo < hi, got {b.tolist()}")
        return cls(b[:, 0].copy(), b[:, 1].copy())

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, float) - self.lo) / (self.hi - self.lo)


class GaussianProcess:
    """Exact GP regression with an ARD squared-exponential kernel (see module docstring).

    Parameters
    ----------
    noise_std:
        Observation-noise standard deviation σ_ε in output units (0 = deterministic simulator;
        only jitter is then added). Ignored when ``fit_noise`` is true.
    fit_noise:
        Estimate σ_ε by maximum likelihood (it is then reported as noise, not jitter).
    bounds:
        ``(d, 2)`` input box; inputs are scaled to ``[0, 1]^d`` (default: already unit).
    """

    def __init__(self, noise_std: float = 0.0, fit_noise: bool = False,
                 bounds: np.ndarray | None = None, n_restarts: int = 3, seed: int | None = 0,
                 jitter: float = BASE_JITTER) -> None:
        if noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        self.noise_std = float(noise_std)
        self.fit_noise = bool(fit_noise)
        self._bounds = bounds
        self.n_restarts = int(n_restarts)
        self.rng = np.random.default_rng(seed)
        self.base_jitter = float(jitter)
        self.theta: np.ndarray | None = None

    # ------------------------------------------------------------------ hyperparameters
    def _unpack(self, theta: np.ndarray) -> tuple[np.ndarray, float, float]:
        d = self._d
        ell = np.exp(theta[:d])
        var = float(np.exp(2.0 * theta[d]))
        if self.fit_noise:
            noise_var = float(np.exp(2.0 * theta[d + 1]))
        else:
            noise_var = (self.noise_std / self.y_scale) ** 2
        return ell, var, noise_var

    def _bounds_list(self) -> list[tuple[float, float]]:
        b = [LOG_LENGTHSCALE_BOUNDS] * self._d + [LOG_SIGNAL_BOUNDS]
        if self.fit_noise:
            b.append(LOG_NOISE_BOUNDS)
        return b

    def _random_start(self) -> np.ndarray:
        d = self._d
        th = [np.log(self.rng.uniform(0.1, 1.0, d)), [np.log(self.rng.uniform(0.5, 2.0))]]
        if self.fit_noise:
            th.append([np.log(1e-2)])
        return np.concatenate(th)

    def neg_log_marginal_likelihood(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """Negative log marginal likelihood of the standardised data and its gradient."""
        u, y = self._u, self._ytil
        n, d = u.shape
        ell, var, noise_var = self._unpack(theta)
        kf = se_ard(u, u, ell, var)
        try:
            low, _ = robust_cholesky(kf + noise_var * np.eye(n), self.base_jitter)
        except np.linalg.LinAlgError:
            return 1e25, np.zeros_like(theta)
        alpha = chol_solve(low, y)
        nll = 0.5 * y @ alpha + np.sum(np.log(np.diag(low))) + 0.5 * n * np.log(2 * np.pi)
        w = chol_solve(low, np.eye(n)) - np.outer(alpha, alpha)  # K^-1 - αα^T
        m = w * kf
        grad = np.empty_like(theta)
        grad[:d] = 0.5 * np.einsum("ab,abd->d", m, self._d2) / ell**2
        grad[d] = np.sum(m)  # 0.5 * tr(W * 2K)
        if self.fit_noise:
            grad[d + 1] = noise_var * np.trace(w)  # 0.5 * tr(W * 2σ²I)
        return float(nll), grad

    # ------------------------------------------------------------------ fit / predict
    def fit(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray | None = None,
            warm_start: np.ndarray | None = None, optimize: bool = True) -> GaussianProcess:
        """Condition on data; θ by MLE unless ``theta`` is given or ``optimize`` is false."""
        x = np.atleast_2d(np.asarray(x, float))
        y = np.asarray(y, float).ravel()
        if x.shape[0] != y.shape[0] or x.shape[0] < 1:
            raise ValueError(f"x and y must hold the same number (>= 1) of rows: {x.shape}, "
                             f"{y.shape}")
        if not np.all(np.isfinite(y)) or not np.all(np.isfinite(x)):
            raise ValueError("GaussianProcess.fit: non-finite training data")
        self._d = x.shape[1]
        self.scaling = Scaling.from_bounds(self._bounds, self._d)
        self._x = x
        self._u = self.scaling.to_unit(x)
        self.y_mean = float(np.mean(y))
        sd = float(np.std(y))
        self.y_scale = sd if sd > 1e-12 else 1.0
        self._ytil = (y - self.y_mean) / self.y_scale
        self._d2 = sq_dists(self._u, self._u)
        if theta is not None:
            self.theta = np.asarray(theta, float)
        elif optimize:
            starts = [] if warm_start is None else [np.asarray(warm_start, float)]
            starts += [self._random_start() for _ in range(max(1, self.n_restarts))]
            self.theta, _ = multistart_lbfgsb(self.neg_log_marginal_likelihood, starts,
                                              self._bounds_list())
        elif self.theta is None:
            self.theta = self._random_start()
        ell, var, noise_var = self._unpack(self.theta)
        k = se_ard(self._u, self._u, ell, var) + noise_var * np.eye(len(y))
        self._chol, self.jitter = robust_cholesky(k, self.base_jitter)
        self._alpha = chol_solve(self._chol, self._ytil)
        return self

    @property
    def lengthscales(self) -> np.ndarray:
        """ARD lengthscales in scaled (unit-box) input units."""
        return self._unpack(self.theta)[0]

    @property
    def signal_variance(self) -> float:
        """Prior variance of f in output units."""
        return self._unpack(self.theta)[1] * self.y_scale**2

    @property
    def noise_variance(self) -> float:
        """σ_ε² in output units (excludes the numerical jitter)."""
        return self._unpack(self.theta)[2] * self.y_scale**2

    def predict(self, x: np.ndarray, return_cov: bool = False
                ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance (or full covariance) of the latent f at ``x``."""
        u = self.scaling.to_unit(np.atleast_2d(x))
        ell, var, _ = self._unpack(self.theta)
        ks = se_ard(u, self._u, ell, var)
        mean = self.y_mean + self.y_scale * (ks @ self._alpha)
        v = tri_solve(self._chol, ks.T)
        if return_cov:
            cov = se_ard(u, u, ell, var) - v.T @ v
            return mean, cov * self.y_scale**2
        s2 = np.maximum(var - np.sum(v**2, axis=0), 0.0)
        return mean, s2 * self.y_scale**2

    def log_marginal_likelihood(self) -> float:
        """log p(y | θ) of the fitted model in standardised units."""
        return -self.neg_log_marginal_likelihood(self.theta)[0]
