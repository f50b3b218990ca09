"""The multifidelity Bayesian minimisation loop (seed paper §III.B; spec mfbo.md §1.3).

``MFBO(objectives, ...)`` minimises the top-level objective f_L with queries at any level:

```
init: LHS design at every level (EGO: top level only); all of it counts in the budget
while spent < budget and no stop rule fired:
    model: re-estimate θ on a schedule (below), otherwise condition the cached model on the
    new observations by a block Cholesky update at fixed θ (exact, O(N²) per point)
    method "ego":     x = argmax EI(x) with y_min = best observed f_L (Jones 1998), level L
    method "mfei":    (x, l) = argmax_l argmax_x MFEI(x, l)
    method "nm-mfei": (x, l) = argmax_l argmax_x U_NM(x, l)   (two-step lookahead)
    evaluate f_l(x); add to the data (failed evaluations are recorded and skipped)
    spent += λ_l / λ_L
return the best observed top-level point (and an optional bounded HF refinement)
```

α2 for deterministic simulators [A]: with σ_ε = 0 Huang's α2 ≡ 1 (spec §3.6 item 3) and MFEI
keeps re-querying a cheap level at points it has already sampled (their HF EI does not drop,
α1 stays high): on Forrester MFEI spent 40 LF calls within 0.01 of each other. The loop
therefore evaluates α2 with σ = max(σ_ε, ``alpha2_floor`` · s_y) (s_y the model's output scale,
floor 1e-2 by default), which makes α2 → 0 at sampled points and ≈ 1 elsewhere — the
"stochastic simulator" reading of Huang's factor. ``alpha2_floor=0`` restores the pure formula.
The GP itself stays noise-free (only jitter).

Model schedule [A] (issue 13; the loop overhead must stay small and flat in N):

* **update** (every iteration without a refit): :meth:`AR1MFGP.update` appends the new points
  to the Cholesky factor at fixed θ and fixed output standardisation — the posterior is exactly
  the one a fresh factorisation at that θ gives;
* **warm refit**: θ by MLE from the previous θ (one L-BFGS-B run, ≤ 30 iterations) once the
  data have grown by ``refit_growth`` (default 10 %, at least one point) since the last fit —
  every iteration while N < 10, every 20th at N = 200;
* **full refit**: warm start plus one random restart (≤ 100 iterations) once N has grown by the
  factor ``restart_growth`` (default 2) since the last full refit — O(log N) of them per run.

The acquisition search (EI/MFEI) evaluates the posterior of one screening set once for every
level — ``n_random`` uniform points, local points around the incumbent and the best sampled
points, and the best candidates of the previous iteration (carried over) — then polishes the
best screening points of each level.

Budget accounting [A] (spec §3.6 item 7): cost in **HF-equivalent** units, spent =
Σ_i λ_{l_i} / λ_L over every evaluation *including the initial design and failed calls*. λ_l is
the measured wall time per point of level l (running mean over all its calls) unless ``costs``
overrides it; the spent budget is recomputed from the current λ estimates. With
``charge_decisions`` the loop's own time (model update and acquisition search) is a cost too:
the measured λ_l = m_l + d̄, m_l the model time per level-l point and d̄ the mean decision time
per point chosen (the same for every level: the decision does not depend on the level it picks),
which is the wall time one more level-l point costs; and spent = (Σ model time + Σ decision
time) / λ_L, the wall time so far in HF-equivalent points. It matters where the models are as
fast as the decision (here: LF ≈ 5 ms, HF ≈ 45 ms, one NM-MFEI decision ≈ 30–50 ms), and is
negligible in the paper's regime (HF ≈ 100× slower than real time), where λ_l is the model time
alone [A].

Stop rules (``stop_reason``): ``"budget"``; ``"target"`` (best f_L <= ``target``);
``"converged"`` — the top-level EI (un-weighted, for the chosen point) stayed below
``acq_tol · (max f_L − min f_L)`` for ``patience`` consecutive iterations; ``"max_iter"``;
``"wall_time"``; ``"no_data"`` (every evaluation failed). ``converged`` in the result is true for
``"target"`` and ``"converged"``.

Batches (q > 1; issue 8): each iteration selects q points by the **Kriging-believer** heuristic
(Ginsbourger, Le Riche & Carraro 2010): after each pick the model is conditioned (θ fixed) on the
fantasy y = μ_l(x) at the chosen level, and the acquisition is re-maximised. The q points are
then evaluated with one batch call per level (so a pool of model servers can run them
concurrently). q = 1 is exactly the sequential algorithm of the paper.
"""
from __future__ import annotations

import concurrent.futures as cf
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from mfdi_core.bayes.acquisition import (
    NonMyopicMFEI,
    effective_best,
    expected_improvement,
    gauss_hermite,
    mfei,
)
from mfdi_core.bayes.mfgp import AR1MFGP
from mfdi_core.bayes.optimize import local_points, maximize, polish_from, polish_levels
from mfdi_core.sampling import latin_hypercube

METHODS = ("ego", "mfei", "nm-mfei")


class FatalObjectiveError(Exception):
    """Raised by an objective when retrying is pointless (e.g. model/map mismatch); not caught."""


@dataclass
class EvalOutcome:
    """What an objective may return instead of a bare array: values plus per-row errors."""

    values: np.ndarray
    errors: list[str | None]


@dataclass
class OptimizationResult:
    """Outcome of :meth:`MFBO.run` (points in the objectives' coordinates)."""

    x: np.ndarray | None
    value: float | None
    method: str
    history: list[dict[str, Any]]
    evaluations: list[int]
    failed_evaluations: list[int]
    model_cost_s: float
    elapsed_s: float
    converged: bool
    stop_reason: str
    budget: float
    spent: float
    costs: list[float]
    iterations: int
    refined_x: np.ndarray | None = None
    refined_value: float | None = None
    refine_evaluations: int = 0
    overhead: list[dict[str, Any]] = field(default_factory=list)
    posterior_x: np.ndarray | None = None
    posterior_value: float | None = None


class MFBO:
    """Multifidelity Bayesian optimiser (see module docstring).

    Parameters
    ----------
    objectives:
        Callables ordered low → high fidelity; each maps an ``(n, d)`` array of points to ``n``
        values (or an :class:`EvalOutcome`). NaN/inf values, exceptions and time-outs are failed
        evaluations.
    bounds:
        ``(d, 2)`` box of the objectives' inputs.
    method:
        ``"ego"`` (top level only, EI), ``"mfei"`` or ``"nm-mfei"``.
    budget:
        Maximum spent cost in HF-equivalent evaluations (> 0).
    costs:
        Fixed λ_l per level (overrides the measured wall time).
    n_init:
        Initial LHS size per level (low → high); default ``[2(d+1), d+1]`` style for MF,
        ``[d+1]`` for EGO (see :func:`default_n_init`).
    noise_std, fit_noise:
        Known observation-noise std per level (original units), or estimate it by MLE
        (``fit_noise``; e.g. for chattering simulators whose output jumps at tiny input changes).
    q:
        Points per iteration (Kriging believer for q > 1).
    charge_decisions:
        Measured costs include the loop's mean decision time per chosen point, and the spent
        budget its decision time (module doc, "Budget accounting"); no effect with fixed
        ``costs``.
    """

    def __init__(self, objectives: Sequence[Callable[[np.ndarray], Any]], bounds: np.ndarray,
                 method: str = "nm-mfei", budget: float = 50.0,
                 costs: Sequence[float] | None = None,
                 seed: int = 0, n_init: Sequence[int] | None = None,
                 noise_std: float | Sequence[float] = 0.0, fit_noise: bool = False, q: int = 1,
                 target: float | None = None,
                 acq_tol: float = 0.0, patience: int = 3, max_iter: int | None = None,
                 max_wall_s: float | None = None, timeout_s: float | None = None,
                 n_random: int | None = None, n_polish: int = 2, n_nodes: int = 10,
                 n_inner: int = 128, n_outer: int = 16, n_inner_top: int = 32,
                 refit_growth: float = 0.1,
                 restart_growth: float = 2.0, n_carry: int = 8,
                 polish_rounds: int = 3, polish_points: int = 32,
                 refine_evals: int = 0, alpha2_floor: float = 1e-2,
                 y_transform: Callable[[np.ndarray], np.ndarray] | None = None,
                 callback: Callable[[dict[str, Any]], None] | None = None,
                 charge_decisions: bool = False) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
        if not (np.isfinite(budget) and budget > 0):
            raise ValueError(f"budget must be a positive number, got {budget}")
        if len(objectives) < 1:
            raise ValueError("at least one objective (fidelity level) is required")
        if method != "ego" and len(objectives) < 2:
            raise ValueError(f"method {method!r} needs >= 2 fidelity levels, got {len(objectives)}")
        if int(q) < 1:
            raise ValueError(f"q must be >= 1, got {q}")
        b = np.asarray(bounds, float)
        if b.ndim != 2 or b.shape[1] != 2 or np.any(b[:, 1] <= b[:, 0]):
            raise ValueError("bounds must be a (d, 2) array with lo < hi")
        self.bounds = b
        self.d = b.shape[0]
        self.method = method
        self.all_objectives = list(objectives)
        self.objectives = [objectives[-1]] if method == "ego" else list(objectives)
        self.L = len(self.objectives)
        self.budget = float(budget)
        if costs is not None:
            c = np.asarray(costs, float)
            c = c[-1:] if method == "ego" and len(c) == len(objectives) else c
            if c.shape != (self.L,) or np.any(~np.isfinite(c)) or np.any(c <= 0):
                raise ValueError(f"costs must be {self.L} positive numbers, got {costs}")
            self.fixed_costs: np.ndarray | None = c
        else:
            self.fixed_costs = None
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)
        self.n_init = list(default_n_init(self.d, self.L) if n_init is None else n_init)
        if method == "ego" and n_init is not None and len(self.n_init) == len(objectives):
            self.n_init = self.n_init[-1:]
        if len(self.n_init) != self.L or any(int(n) < 0 for n in self.n_init):
            raise ValueError(f"n_init must give {self.L} non-negative sizes, got {n_init}")
        ns = np.broadcast_to(np.asarray(noise_std, float), (len(objectives),))
        self.noise_std = ns[-1:].copy() if method == "ego" else ns.copy()
        self.fit_noise = bool(fit_noise)
        self.q = int(q)
        self.target = target
        self.acq_tol = float(acq_tol)
        self.patience = int(patience)
        self.max_iter = max_iter
        self.max_wall_s = max_wall_s
        self.timeout_s = timeout_s
        self.n_random = int(n_random) if n_random is not None else max(256, 64 * self.d)
        self.n_polish = int(n_polish)
        self.n_nodes = int(n_nodes)
        self.n_inner = int(n_inner)
        self.n_outer = int(n_outer)
        self.n_inner_top = int(n_inner_top)
        if not (refit_growth >= 0 and restart_growth >= 1):
            raise ValueError("refit_growth must be >= 0 and restart_growth >= 1, got "
                             f"{refit_growth}, {restart_growth}")
        self.refit_growth = float(refit_growth)
        self.restart_growth = float(restart_growth)
        self.n_carry = int(n_carry)
        self.polish_rounds = int(polish_rounds)
        self.polish_points = int(polish_points)
        self.refine_evals = int(refine_evals)
        self.alpha2_floor = float(alpha2_floor)
        self.y_transform = y_transform
        self.callback = callback
        # data (unit coordinates)
        self.X = np.empty((0, self.d))
        self.lev = np.empty(0, int)
        self.y = np.empty(0)          # raw objective values
        self.history: list[dict[str, Any]] = []
        self.time_per_level = np.zeros(self.L)
        self.charge_decisions = bool(charge_decisions)
        self.decision_s = 0.0           # loop time of the iterations (update + acquisition)
        self.decision_points = 0        # points those iterations chose
        self.points_per_level = np.zeros(self.L, int)
        self.failed_per_level = np.zeros(self.L, int)
        self.model_cost_s = 0.0
        self.theta: np.ndarray | None = None
        self.model: AR1MFGP | None = None
        self._n_refit = 0               # N at the last θ estimate
        self._n_full = 0                # N at the last full (multi-start) estimate
        self._carry = np.empty((0, self.d))   # best candidates of the previous iteration
        self._executor: cf.ThreadPoolExecutor | None = None
        self._t0 = 0.0

    # ------------------------------------------------------------------ costs and budget
    def costs(self) -> np.ndarray:
        """Current λ_l: fixed, or the running mean wall time per point (1.0 before any call)."""
        if self.fixed_costs is not None:
            return self.fixed_costs
        lam = np.where(self.points_per_level > 0,
                       self.time_per_level / np.maximum(self.points_per_level, 1), np.nan)
        if np.all(np.isnan(lam)):
            return np.ones(self.L)
        fill = np.nanmax(lam)
        lam = np.where(np.isnan(lam), fill, lam)
        if self.charge_decisions and self.decision_points:
            lam = lam + self.decision_s / self.decision_points
        return np.maximum(lam, 1e-9)

    def spent(self) -> float:
        """Spent budget in HF-equivalent evaluations (every attempted point counts; with
        ``charge_decisions`` the wall time of models and decisions over λ_L)."""
        lam = self.costs()
        if self.charge_decisions and self.fixed_costs is None:
            return float((np.sum(self.time_per_level) + self.decision_s) / lam[-1])
        return float(np.sum(self.points_per_level * lam) / lam[-1])

    # ------------------------------------------------------------------ evaluation
    def _to_obj(self, u: np.ndarray) -> np.ndarray:
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        return lo + np.clip(u, 0.0, 1.0) * (hi - lo)

    def _call(self, level: int, x: np.ndarray) -> tuple[np.ndarray, list[str | None], float]:
        fn = self.objectives[level]
        n = x.shape[0]
        t = time.perf_counter()
        try:
            if self.timeout_s is None:
                out = fn(x)
            else:
                if self._executor is None:
                    self._executor = cf.ThreadPoolExecutor(max_workers=1)
                fut = self._executor.submit(fn, x)
                try:
                    out = fut.result(timeout=self.timeout_s)
                except cf.TimeoutError:
                    # the stuck call keeps its thread; later calls use a fresh one
                    self._executor.shutdown(wait=False, cancel_futures=True)
                    self._executor = None
                    dt = time.perf_counter() - t
                    return np.full(n, np.nan), [f"timeout after {self.timeout_s:g} s"] * n, dt
        except FatalObjectiveError:
            raise
        except Exception as exc:  # noqa: BLE001 - any model failure is a failed evaluation
            dt = time.perf_counter() - t
            return np.full(n, np.nan), [f"{type(exc).__name__}: {exc}"] * n, dt
        dt = time.perf_counter() - t
        if isinstance(out, EvalOutcome):
            vals, errs = np.asarray(out.values, float).ravel(), list(out.errors)
        else:
            try:
                vals = np.asarray(out, float).ravel()
            except (TypeError, ValueError):
                return np.full(n, np.nan), ["objective returned a non-numeric result"] * n, dt
            errs = [None] * len(vals)
        if vals.shape != (n,) or len(errs) != n:
            return (np.full(n, np.nan),
                    [f"objective returned {vals.size} values for {n} points"] * n, dt)
        errs = [e if e is not None else (None if np.isfinite(v) else "non-finite value")
                for v, e in zip(vals, errs, strict=True)]
        vals = np.where([e is None for e in errs], vals, np.nan)
        return vals, errs, dt

    def _evaluate(self, level: int, u: np.ndarray, phase: str, iteration: int,
                  loop_t0: float, acq: float | None = None) -> np.ndarray:
        x = self._to_obj(u)
        vals, errs, dt = self._call(level, x)
        n = u.shape[0]
        self.time_per_level[level] += dt
        self.points_per_level[level] += n
        self.model_cost_s += dt
        ok = np.isfinite(vals)
        self.failed_per_level[level] += int(np.sum(~ok))
        if np.any(ok):
            self.X = np.vstack([self.X, u[ok]])
            self.lev = np.concatenate([self.lev, np.full(int(np.sum(ok)), level)])
            self.y = np.concatenate([self.y, vals[ok]])
        best = self.best()
        loop_time = time.perf_counter() - loop_t0
        for i in range(n):
            rec = {"iteration": iteration, "phase": phase, "x": x[i].tolist(),
                   "fidelity": self._level_index(level), "value": float(vals[i]) if ok[i] else None,
                   "ok": bool(ok[i]), "error": errs[i], "model_time_s": dt / n,
                   "loop_time_s": loop_time, "spent": self.spent(),
                   "elapsed_s": time.perf_counter() - self._t0,
                   "best_value": None if best is None else best[1], "acquisition": acq}
            self.history.append(rec)
            if self.callback is not None:
                self.callback(rec)
        return vals

    def _level_index(self, level: int) -> int:
        """Fidelity index in the caller's numbering (EGO uses only the top objective)."""
        return len(self.all_objectives) - 1 if self.method == "ego" else level

    def best(self) -> tuple[np.ndarray, float] | None:
        """Best observed top-level point (unit coordinates) and value."""
        top = self.lev == self.L - 1
        if not np.any(top):
            return None
        i = int(np.argmin(np.where(top, self.y, np.inf)))
        return self.X[i], float(self.y[i])

    # ------------------------------------------------------------------ model
    def _fit(self, iteration: int) -> AR1MFGP:
        """The model for this iteration (see "Model schedule" in the module docstring)."""
        return self._model(iteration)[0]

    def _model(self, iteration: int) -> tuple[AR1MFGP, str]:
        """Return (model, what was done: "full" | "warm" | "update" | "none")."""
        n = len(self.y)
        m = self.model
        if m is not None and m.n_train == n:
            return m, "none"
        y = self.y if self.y_transform is None else np.asarray(self.y_transform(self.y), float)
        full = m is None or self.theta is None or n >= self.restart_growth * self._n_full
        warm = n - self._n_refit >= max(1.0, self.refit_growth * self._n_refit)
        if m is not None and not (full or warm):
            k = m.n_train
            try:
                m.update(self.X[k:], self.lev[k:], y[k:])
                return m, "update"
            except (np.linalg.LinAlgError, ValueError):
                full = True
        model = AR1MFGP(self.L, noise_std=self._noise_in_model_units(), fit_noise=self.fit_noise,
                        seed=self.seed + iteration)
        nr = 3 if self.theta is None else (1 if full else 0)
        try:
            model.fit(self.X, self.lev, y, warm_start=self.theta, n_restarts=nr,
                      maxiter=100 if full else 30)
        except np.linalg.LinAlgError:
            model.fit(self.X, self.lev, y, n_restarts=3)
            full = True
        self.theta = model.theta
        self.model = model
        self._n_refit = n
        if full:
            self._n_full = n
        return model, "full" if full else "warm"

    def _noise_in_model_units(self) -> np.ndarray:
        return self.noise_std if self.y_transform is None else np.zeros(self.L)

    def _alpha2_std(self, model: AR1MFGP) -> np.ndarray:
        """σ used by α2: the model noise, floored at ``alpha2_floor · s_y`` [A] (see module doc)."""
        return np.maximum(np.sqrt(model.noise_variances), self.alpha2_floor * model.y_scale)

    # ------------------------------------------------------------------ acquisition
    def _anchors(self, model: AR1MFGP) -> np.ndarray:
        xs, _ = effective_best(model)
        top = self.lev == self.L - 1
        anchors = [xs[None, :]]
        if np.any(top):
            order = np.argsort(np.where(top, self.y, np.inf))[: min(3, int(np.sum(top)))]
            anchors.append(self.X[order])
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
            keep.append(xs[np.argsort(-f)[: self.n_carry]])
        self._carry = np.vstack(keep)

    def _select(self, model: AR1MFGP, iteration: int) -> tuple[np.ndarray, int, float, float]:
        """Return (u, level, acquisition value, top-level EI at u)."""
        costs = self.costs()
        noise = np.sqrt(model.noise_variances)
        a2 = self._alpha2_std(model)
        extra = local_points(self._anchors(model), 8, self.rng)
        xs = self._screen_set(extra)
        if self.method == "ego":
            best = self.best()
            y_min = best[1] if best is not None else float(np.min(model.train_y))
            if self.y_transform is not None and best is not None:
                y_min = float(np.asarray(self.y_transform(np.array([y_min])))[0])

            def ei(x: np.ndarray) -> np.ndarray:
                c = model.precompute(x)
                return expected_improvement(c.mean[0], c.var[0], y_min)

            fs = ei(xs)
            x, f = polish_from(ei, xs, fs, self.rng, self.n_polish, rounds=self.polish_rounds,
                               n_local=self.polish_points)
            self._remember(xs, fs, [x])
            return x, 0, f, f
        _, y_best = effective_best(model)
        # one posterior evaluation of the screening set feeds MFEI at every level
        screen = mfei(model.precompute(xs), y_best, costs, a2)          # (L, m)
        screen = np.where(np.isfinite(screen), screen, -np.inf)

        def acq_all(x: np.ndarray) -> np.ndarray:
            return mfei(model.precompute(x), y_best, costs, a2)

        polished = polish_levels(acq_all, xs, screen, self.rng, self.n_polish,
                                 rounds=self.polish_rounds, n_local=self.polish_points)
        per_level = [(x, f, xs, screen[lv]) for lv, (x, f) in enumerate(polished)]
        self._remember(xs, screen, [p[0] for p in per_level])
        if self.method == "mfei":
            lv = int(np.argmax([p[1] for p in per_level]))
            x = per_level[lv][0]
            ei_top = float(mfei(model.precompute(x[None]), y_best, costs, a2)[-1, 0])
            return x, lv, per_level[lv][1], ei_top
        # NM-MFEI: inner candidate set shared by all fantasies; outer = screening of the best
        # MFEI candidates of each level + polish.
        inner_parts = [self.rng.random((self.n_inner, self.d)), extra[:: max(1, len(extra) // 64)]]
        for p in per_level:
            top_idx = np.argsort(-p[3])[: self.n_inner_top]
            inner_parts += [p[0][None], p[2][top_idx]]
        inner = np.vstack(inner_parts)
        nodes, weights = gauss_hermite(self.n_nodes)
        guard = 1e-3 * max(p[1] for p in per_level)
        u_nm = NonMyopicMFEI(model, inner, costs, noise, nodes, weights, alpha2_std=a2,
                             min_first=guard)
        best: tuple[float, np.ndarray, int] = (-np.inf, per_level[-1][0], self.L - 1)
        for lv in range(self.L):
            p = per_level[lv]
            cand_idx = np.argsort(-p[3])[: self.n_outer]
            cands = np.vstack([p[0][None], p[2][cand_idx], self.rng.random((4, self.d))])

            def un(x: np.ndarray, lv: int = lv) -> np.ndarray:
                return u_nm(x, lv)

            x, f, _, _ = maximize(un, self.d, self.rng, 0, cands, n_polish=1, rounds=2, n_local=24)
            if f > best[0]:
                best = (f, x, lv)
        f, x, lv = best
        ei_top = float(mfei(model.precompute(x[None]), y_best, costs, a2)[-1, 0])
        return x, lv, f, ei_top

    def _select_batch(self, model: AR1MFGP, iteration: int
                      ) -> list[tuple[np.ndarray, int, float, float]]:
        picks = []
        m = model
        for j in range(self.q):
            u, lv, a, ei_top = self._select(m, iteration)
            picks.append((u, lv, a, ei_top))
            if j < self.q - 1:
                mu, _ = m.predict(u[None], lv)  # Kriging believer: fantasy y = posterior mean
                m = m.condition(u[None], [lv], mu)
        return picks

    # ------------------------------------------------------------------ run
    def _stop(self, iteration: int, stall: int) -> str | None:
        best = self.best()
        if self.target is not None and best is not None and best[1] <= self.target:
            return "target"
        if self.spent() >= self.budget - 1e-12:
            return "budget"
        if self.max_iter is not None and iteration >= self.max_iter:
            return "max_iter"
        if self.max_wall_s is not None and time.perf_counter() - self._t0 >= self.max_wall_s:
            return "wall_time"
        if self.acq_tol > 0 and stall >= self.patience:
            return "converged"
        return None

    def run(self) -> OptimizationResult:
        """Run the loop until a stop rule fires; return an :class:`OptimizationResult`.

        BLAS is limited to one thread while the loop runs: the matrices are small (N ≲ a few
        hundred) and OpenBLAS thread wake-ups made every GP fit ~5× slower on this machine.
        """
        with threadpool_limits(limits=1, user_api="blas"):
            return self._run()

    def _run(self) -> OptimizationResult:
        self._t0 = time.perf_counter()
        t_loop = self._t0
        for lv in range(self.L):
            n = int(self.n_init[lv])
            if n > 0:
                u = latin_hypercube(n, self.d, self.seed * 1000 + 17 * lv + 1)
                self._evaluate(lv, u, "init", 0, t_loop)
        iteration, stall, stop = 0, 0, None
        overhead: list[dict[str, Any]] = []
        while True:
            if len(self.y) == 0:
                stop = "no_data"
                break
            stop = self._stop(iteration, stall)
            if stop is not None:
                break
            iteration += 1
            t_loop = time.perf_counter()
            try:
                model, model_step = self._model(iteration)
            except (np.linalg.LinAlgError, ValueError):
                stop = "model_error"
                break
            t_fit = time.perf_counter()
            picks = self._select_batch(model, iteration)
            t_acq = time.perf_counter()
            overhead.append({"n": float(len(self.y)), "fit_s": t_fit - t_loop,
                             "acq_s": t_acq - t_fit, "model": model_step})
            self.decision_s += t_acq - t_loop
            self.decision_points += len(picks)
            y_top = self.y[self.lev == self.L - 1]
            scale = float(np.ptp(y_top)) if len(y_top) > 1 else float(np.ptp(self.y) or 1.0)
            if max(p[3] for p in picks) < self.acq_tol * max(scale, 1e-300):
                stall += 1
            else:
                stall = 0
            for lv in sorted({p[1] for p in picks}):
                us = np.vstack([p[0] for p in picks if p[1] == lv])
                acq = max(p[2] for p in picks if p[1] == lv)
                self._evaluate(lv, us, "search", iteration, t_loop, acq)
        result = self._result(stop or "budget", iteration, overhead)
        self._posterior_best(result, iteration + 1)
        if self.refine_evals > 0:
            self._refine(result)
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
        result.elapsed_s = time.perf_counter() - self._t0
        return result

    def _result(self, stop: str, iteration: int, overhead: list[dict[str, Any]]
                ) -> OptimizationResult:
        best = self.best()
        n_all = len(self.all_objectives)
        evals = [0] * n_all
        failed = [0] * n_all
        for lv in range(self.L):
            evals[self._level_index(lv)] = int(self.points_per_level[lv])
            failed[self._level_index(lv)] = int(self.failed_per_level[lv])
        costs = [float("nan")] * n_all
        for lv, c in enumerate(self.costs()):
            costs[self._level_index(lv)] = float(c)
        return OptimizationResult(
            x=None if best is None else self._to_obj(best[0]),
            value=None if best is None else best[1], method=self.method,
            history=self.history, evaluations=evals, failed_evaluations=failed,
            model_cost_s=self.model_cost_s, elapsed_s=time.perf_counter() - self._t0,
            converged=stop in ("target", "converged"), stop_reason=stop, budget=self.budget,
            spent=self.spent(), costs=costs, iterations=iteration, overhead=overhead)

    def _posterior_best(self, result: OptimizationResult, iteration: int) -> None:
        """Plug-in estimate: the observed top-level point of least posterior mean μ_L(x).

        For noisy objectives the best *observation* is biased low (it is the luckiest draw);
        the minimiser of the posterior mean over the sampled points is the rule Picheny, Wagner
        & Ginsbourger (2013, "A benchmark of kriging-based infill criteria for noisy
        optimization", SMO 48:607) recommend. Falls back to the best observation.
        """
        top = self.lev == self.L - 1
        if int(np.sum(top)) < 2:
            return
        try:
            model = self._fit(iteration)
            mu, _ = model.predict(self.X[top], self.L - 1)
        except (np.linalg.LinAlgError, ValueError):
            return
        i = int(np.argmin(mu))
        result.posterior_x = self._to_obj(self.X[top][i])
        result.posterior_value = float(mu[i])

    def _refine(self, result: OptimizationResult) -> None:
        """Bounded Nelder–Mead on the top level from the incumbent, ``refine_evals`` calls [A]."""
        from scipy.optimize import minimize

        best = self.best()
        if best is None:
            return
        top = self.L - 1
        x0 = best[0]
        simplex = [x0]
        for j in range(self.d):
            e = x0.copy()
            e[j] = x0[j] + 0.05 if x0[j] + 0.05 <= 1.0 else x0[j] - 0.05
            simplex.append(e)
        n_before = len(self.history)

        def f(u: np.ndarray) -> float:
            v = self._evaluate(top, np.clip(u, 0, 1)[None], "refine", result.iterations + 1,
                               time.perf_counter())[0]
            return float(v) if np.isfinite(v) else 1e300

        minimize(f, x0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * self.d,
                 options={"maxfev": self.refine_evals, "initial_simplex": np.array(simplex),
                          "xatol": 1e-6, "fatol": 0.0})
        result.refine_evaluations = len(self.history) - n_before
        nb = self.best()
        result.refined_x = self._to_obj(nb[0])
        result.refined_value = nb[1]
        result.history = self.history


def default_n_init(d: int, n_levels: int) -> list[int]:
    """Initial LHS sizes [A]: top level d + 1 (min 3); each lower level twice the next one."""
    top = max(3, d + 1)
    sizes = [top]
    for _ in range(n_levels - 1):
        sizes.insert(0, 2 * sizes[0])
    return sizes
