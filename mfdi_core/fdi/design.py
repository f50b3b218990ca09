"""Designed HF runs around a point: a Jacobian regressed on them, and the noise they carry.

The HF signal is its expected value plus a switching realisation (``docs/identifiability.md``
§1), so derivatives come from averaged runs. Two-level designs spend those runs better than
central differences (:func:`regression_jacobian`). Replicate runs at one point measure how
much of the run noise falls along the fault signatures (:func:`projected_noise`): on the EMA
with I and two phase currents, 5–120× what a per-sample (white in time) noise model predicts
along the strongest directions, because a switching realisation changes the mean current
during a manoeuvre much as a small fault would. (The residuals of the design runs themselves
are no substitute: at a step of 0.01–0.025 they keep the signal's odd nonlinear terms, which
project onto the signatures too; measured, they overstate the noise 1.2–3×.)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mfdi_core.fdi.identifiability import RealisationModel, Realisations


@dataclass
class DesignRuns:
    """HF runs at perturbed inputs, kept so that a Jacobian can be regressed on all of them.

    ``K`` (m × d) the inputs actually run (after clipping to the bounds), ``S`` (m × n) the
    observed signals, ``centre`` (m × d) the centre each run was drawn around.
    """

    K: np.ndarray
    S: np.ndarray
    centre: np.ndarray

    def __add__(self, other: DesignRuns) -> DesignRuns:
        return DesignRuns(np.vstack([self.K, other.K]), np.vstack([self.S, other.S]),
                          np.vstack([self.centre, other.centre]))


def design_size(runs: int, d: int = 7) -> int:
    """Runs :func:`design_runs` makes when asked for ``runs`` in d inputs: whole blocks of 2q,
    q the next power of two above d (16 for the 7 faults)."""
    q = 1 << int(d).bit_length()
    return 2 * q * max(int(round(int(runs) / (2 * q))), 1)


def design_runs(model: RealisationModel, c: np.ndarray, step: float, runs: int,
                reals: Realisations, bounds: tuple[object, object] = (0.0, 1.0)) -> DesignRuns:
    """About ``runs`` HF runs at c + step·x, x the rows of folded-over two-level designs.

    Each block is a Hadamard matrix of order q (the next power of two above d) without its
    column of ones, columns sign-flipped at random: d orthogonal ±1 columns in q rows, so every
    column's slope is estimated with all q runs (Plackett & Burman 1946, *Biometrika* 33:305).
    Each block comes with its fold-over (−x): the slope is then orthogonal to every even term of
    μ around c (x_i x_j, x_i²) and carries no second-order bias, like a central difference
    (Box, Hunter & Hunter, *Statistics for Experimenters*, 2005, §6.9). Blocks: round(runs/2q),
    at least one. Near a bound the design is centred ``step`` inside it. The signs are drawn
    from the first realisation number (reproducible).
    """
    from scipy.linalg import hadamard

    c = np.asarray(c, float)
    d = c.size
    q = 1 << d.bit_length()  # > d
    H = hadamard(q)[:, 1:d + 1].astype(float)
    blocks = design_size(runs, d) // (2 * q)
    rs = reals.take(2 * q * blocks)
    rng = np.random.default_rng(int(rs[0]))
    X = np.vstack([np.vstack([H, -H]) * rng.choice([-1.0, 1.0], size=d) for _ in range(blocks)])
    # centred inside the bounds, so that no pair is clipped out of its symmetry (which would
    # keep even terms in its difference); J at c is still the regression's slope
    lo = np.broadcast_to(np.asarray(bounds[0], float), c.shape)
    hi = np.broadcast_to(np.asarray(bounds[1], float), c.shape)
    h = float(step)
    inner = np.where(hi - lo > 2 * h, np.clip(c, lo + h, hi - h), c)
    K = np.clip(inner + h * X, lo, hi)
    S = np.asarray(model(K, rs), float)
    return DesignRuns(K, S, np.tile(c, (len(K), 1)))


def regression_jacobian(runs: DesignRuns, c: np.ndarray, radius: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """J = ∂μ/∂c at c by least squares on the design runs (those drawn within ``radius``):

        S_m = μ(c) + J (K_m − c) + noise_m,     Ĵ = [(AᵀA)⁻¹ Aᵀ S]_{1:},   A = [1, K − c],

    and the variance factor g_i = [(AᵀA)⁻¹]_ii of each column, so Var Ĵ_ji = σ_j² g_i for a
    value of one-run switching variance σ_j² (Draper & Smith, *Applied Regression Analysis*,
    1998, eq. 5.2.1). Every run informs every column: with P runs of an orthogonal design at
    ±h, g_i = 1/(P h²), d/2 = 3.5 times less than a central difference of the same P runs
    (2σ²/(R·4h²), P = 2dR); and all runs near the centre can be pooled as it moves.
    """
    c = np.asarray(c, float)
    keep = np.ones(len(runs.K), bool) if radius is None else \
        np.max(np.abs(runs.centre - c), axis=1) <= radius + 1e-12
    A = np.hstack([np.ones((int(keep.sum()), 1)), runs.K[keep] - c])
    G = np.linalg.pinv(A.T @ A)
    coef = G @ (A.T @ runs.S[keep])
    return coef[1:].T, np.diag(G)[1:].copy()


def projected_noise(J: np.ndarray, noise: np.ndarray, dof: int | None = None,
                    normal: np.ndarray | None = None) -> np.ndarray:
    """Cov(B e) of the Gauss–Newton map B = F⁻¹Jᵀ (whitened J; F = JᵀJ, or ``normal``, e.g.
    corrected for J's own noise) over noise samples e (rows):

        C = Σ_m (B e_m)(B e_m)ᵀ / dof,     dof = number of rows unless given (regression
                                           residuals: :func:`design_residuals`' dof).

    Under a white noise of variance v, C = v (JᵀJ)⁻¹. If the noise is Σ = v I + J Σ_k Jᵀ (a
    realisation acting like a fault change δk of covariance Σ_k) then C = v (JᵀJ)⁻¹ + Σ_k, which
    is also the Cramér–Rao bound (JᵀΣ⁻¹J)⁻¹ of that noise (Woodbury identity; Kay 1993, eq.
    3.31 with a non-white Σ): a linear estimator's covariance measured from the noise itself,
    with no assumption on its shape (the sandwich form of White 1980, *Econometrica* 48:817).
    ``noise`` rows are deviations from their mean (replicate runs): pass ``dof`` = rows − 1.
    """
    J = np.asarray(J, float)
    E = np.atleast_2d(np.asarray(noise, float))
    F = J.T @ J if normal is None else np.asarray(normal, float)
    try:
        B = np.linalg.solve(F, (E @ J).T).T
    except np.linalg.LinAlgError:
        B = (np.linalg.pinv(F) @ (E @ J).T).T
    n = len(E) if dof is None else int(dof)
    return B.T @ B / max(n, 1)
