"""One class per acquisition method, behind one interface: pick the next (point, level).

Every strategy screens the same kind of candidate set, then maximises its own criterion
(docs/mfbo.md §1.3, §2.2):

* :class:`EGOStrategy` — ``x = argmax EI(x)``, y_min the best observed f_L (Jones 1998), top
  level only;
* :class:`MFEIStrategy` — ``(x, l) = argmax_l argmax_x MFEI(x, l)`` (Huang et al. 2006);
* :class:`NMMFEIStrategy` — ``(x, l) = argmax_l argmax_x U_NM(x, l)``, the two-step lookahead of
  Di Fiore & Mainini (docs/mfbo.md §1.2), searched from the best MFEI candidates.

Screening set [A]: ``n_random`` uniform points, local points around the anchors (Huang's
effective best and the three best top-level observations) and the best candidates of the
previous iteration (carried over); the posterior of the set is evaluated once for every level,
then the best screening points of each level are polished.

α2 for deterministic simulators [A]: with σ_ε = 0 Huang's α2 ≡ 1 (docs/mfbo.md §3.6 item 3) and
MFEI keeps re-querying a cheap level at points it has already sampled (their HF EI does not
drop, α1 stays high): on Forrester MFEI spent 40 LF calls within 0.01 of each other. α2 is
therefore evaluated with σ = max(σ_ε, ``alpha2_floor`` · s_y) (s_y the model's output scale),
which makes α2 → 0 at sampled points and ≈ 1 elsewhere — the "stochastic simulator" reading of
Huang's factor. ``alpha2_floor = 0`` restores the pure formula; the GP itself stays noise-free.

Batches (q > 1): :meth:`SelectionStrategy.select_batch` picks q points by the
**Kriging-believer** heuristic (Ginsbourger, Le Riche & Carraro 2010): after each pick the model
is conditioned (θ fixed) on the fantasy y = μ_l(x) at the chosen level and the acquisition is
re-maximised. q = 1 is exactly the sequential algorithm of the paper.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import numpy as np

from mfdi_core.bayes.acquisition import (
    NonMyopicMFEI,
    effective_best,
    expected_improvement,
    gauss_hermite,
    mfei,
)
from mfdi_core.bayes.mfgp import AR1MFGP
from mfdi_core.bayes.observations import Observations
from mfdi_core.bayes.optimize import local_points, maximize, polish_from, polish_levels
from mfdi_core.bayes.options import SearchOptions


class Pick(NamedTuple):
    """One chosen point: unit coordinates, level, acquisition value, top-level EI there."""

    u: np.ndarray
    level: int
    value: float
    ei_top: float


class SelectionStrategy(ABC):
    """The interface of a method: :meth:`select` one point, :meth:`select_batch` q points."""

    name: ClassVar[str]

    def __init__(self, n_levels: int, d: int, options: SearchOptions, rng: np.random.Generator,
                 y_transform: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.n_levels = int(n_levels)
        self.d = int(d)
        self.options = options
        self.n_random = options.screening_size(d)
        self.rng = rng
        self.y_transform = y_transform
        self._carry = np.empty((0, self.d))   # best candidates of the previous iteration

    def select(self, model: AR1MFGP, data: Observations, costs: np.ndarray) -> Pick:
        """The next point and level for this model, the data behind it and the costs λ_l."""
        extra = local_points(self._anchors(model, data), 8, self.rng)
        xs = self._screen_set(extra)
        return self._choose(model, data, costs, xs, extra)

    def select_batch(self, model: AR1MFGP, data: Observations, costs: np.ndarray, q: int
                     ) -> list[Pick]:
        """q points by the Kriging believer (module docstring)."""
        picks = []
        m = model
        for j in range(q):
            pick = self.select(m, data, costs)
            picks.append(pick)
            if j < q - 1:
                mu, _ = m.predict(pick.u[None], pick.level)  # fantasy y = posterior mean
                m = m.condition(pick.u[None], [pick.level], mu)
        return picks

    @abstractmethod
    def _choose(self, model: AR1MFGP, data: Observations, costs: np.ndarray, xs: np.ndarray,
                extra: np.ndarray) -> Pick:
        """Maximise the criterion from the screening set ``xs`` (``extra``: its local part)."""

    def _anchors(self, model: AR1MFGP, data: Observations) -> np.ndarray:
        xs, _ = effective_best(model)
        top = data.top()
        anchors = [xs[None, :]]
        if np.any(top):
            order = np.argsort(np.where(top, data.y, np.inf))[: min(3, int(np.sum(top)))]
            anchors.append(data.X[order])
        return np.vstack(anchors)

    def _screen_set(self, extra: np.ndarray) -> np.ndarray:
        parts = [self.rng.random((self.n_random, self.d)), extra]
        if len(self._carry):
            parts.append(self._carry)
        return np.vstack(parts)

    def _remember(self, xs: np.ndarray, fs: np.ndarray, picks: list[np.ndarray]) -> None:
        """Carry the best screening points (per level) and the polished optima over."""
        keep = [np.atleast_2d(p) for p in picks]
        for f in np.atleast_2d(fs):
            keep.append(xs[np.argsort(-f)[: self.options.n_carry]])
        self._carry = np.vstack(keep)

    def alpha2_std(self, model: AR1MFGP) -> np.ndarray:
        """σ used by α2: the model noise, floored at ``alpha2_floor · s_y`` [A]."""
        return np.maximum(np.sqrt(model.noise_variances),
                          self.options.alpha2_floor * model.y_scale)


class EGOStrategy(SelectionStrategy):
    """Efficient global optimisation on the top level: maximise EI with y_min observed."""

    name = "ego"

    def _choose(self, model: AR1MFGP, data: Observations, costs: np.ndarray, xs: np.ndarray,
                extra: np.ndarray) -> Pick:
        best = data.best()
        y_min = best[1] if best is not None else float(np.min(model.train_y))
        if self.y_transform is not None and best is not None:
            y_min = float(np.asarray(self.y_transform(np.array([y_min])))[0])

        def ei(x: np.ndarray) -> np.ndarray:
            c = model.precompute(x)
            return expected_improvement(c.mean[0], c.var[0], y_min)

        fs = ei(xs)
        o = self.options
        x, f = polish_from(ei, xs, fs, self.rng, o.n_polish, rounds=o.polish_rounds,
                           n_local=o.polish_points)
        self._remember(xs, fs, [x])
        return Pick(x, 0, f, f)


class MFEIStrategy(SelectionStrategy):
    """Huang's multifidelity EI: the best (point, level) of MFEI over every level."""

    name = "mfei"

    def _per_level(self, model: AR1MFGP, costs: np.ndarray, xs: np.ndarray
                   ) -> tuple[list[tuple[np.ndarray, float]], np.ndarray, float]:
        """Polished MFEI optimum of every level, the screening values (L, m), and y**."""
        _, y_best = effective_best(model)
        a2 = self.alpha2_std(model)
        # one posterior evaluation of the screening set feeds MFEI at every level
        screen = mfei(model.precompute(xs), y_best, costs, a2)          # (L, m)
        screen = np.where(np.isfinite(screen), screen, -np.inf)

        def acq_all(x: np.ndarray) -> np.ndarray:
            return mfei(model.precompute(x), y_best, costs, a2)

        o = self.options
        polished = polish_levels(acq_all, xs, screen, self.rng, o.n_polish,
                                 rounds=o.polish_rounds, n_local=o.polish_points)
        self._remember(xs, screen, [x for x, _ in polished])
        return polished, screen, y_best

    def _ei_top(self, model: AR1MFGP, x: np.ndarray, y_best: float, costs: np.ndarray) -> float:
        return float(mfei(model.precompute(x[None]), y_best, costs,
                          self.alpha2_std(model))[-1, 0])

    def _choose(self, model: AR1MFGP, data: Observations, costs: np.ndarray, xs: np.ndarray,
                extra: np.ndarray) -> Pick:
        polished, _, y_best = self._per_level(model, costs, xs)
        lv = int(np.argmax([f for _, f in polished]))
        x, f = polished[lv]
        return Pick(x, lv, f, self._ei_top(model, x, y_best, costs))


class NMMFEIStrategy(MFEIStrategy):
    """Non-myopic MFEI: U_NM maximised from the best MFEI candidates of each level."""

    name = "nm-mfei"

    def _choose(self, model: AR1MFGP, data: Observations, costs: np.ndarray, xs: np.ndarray,
                extra: np.ndarray) -> Pick:
        polished, screen, y_best = self._per_level(model, costs, xs)
        o = self.options
        # inner candidate set shared by all fantasies; outer = screening of the best MFEI
        # candidates of each level + polish
        inner_parts = [self.rng.random((o.n_inner, self.d)), extra[:: max(1, len(extra) // 64)]]
        for (x, _), fs in zip(polished, screen, strict=True):
            inner_parts += [x[None], xs[np.argsort(-fs)[: o.n_inner_top]]]
        nodes, weights = gauss_hermite(o.n_nodes)
        guard = 1e-3 * max(f for _, f in polished)
        u_nm = NonMyopicMFEI(model, np.vstack(inner_parts), costs,
                             np.sqrt(model.noise_variances), nodes, weights,
                             alpha2_std=self.alpha2_std(model), min_first=guard)
        best: tuple[float, np.ndarray, int] = (-np.inf, polished[-1][0], self.n_levels - 1)
        for lv in range(self.n_levels):
            cand_idx = np.argsort(-screen[lv])[: o.n_outer]
            cands = np.vstack([polished[lv][0][None], xs[cand_idx],
                               self.rng.random((4, self.d))])

            def un(x: np.ndarray, lv: int = lv) -> np.ndarray:
                return u_nm(x, lv)

            x, f, _, _ = maximize(un, self.d, self.rng, 0, cands, n_polish=1, rounds=2,
                                  n_local=24)
            if f > best[0]:
                best = (f, x, lv)
        f, x, lv = best
        return Pick(x, lv, f, self._ei_top(model, x, y_best, costs))


STRATEGIES: dict[str, type[SelectionStrategy]] = {
    cls.name: cls for cls in (EGOStrategy, MFEIStrategy, NMMFEIStrategy)}
