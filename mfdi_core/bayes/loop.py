"""The multifidelity Bayesian minimisation loop (seed paper §III.B; docs/mfbo.md §1.3).

``MFBO(objectives, ...)`` minimises the top-level objective f_L with queries at any level:

```
init: LHS design at every level (EGO: top level only); all of it counts in the budget
while spent < budget and no stop rule fired:
    model: re-estimate θ on a schedule, otherwise condition the cached model on the new
    observations by a block Cholesky update at fixed θ         (refit_schedule.RefitSchedule)
    (x, l) = the method's pick (q picks for a batch)            (strategies: EGO, MFEI, NM-MFEI)
    evaluate f_l(x); failed evaluations are recorded and skipped (objective_calls)
    spent += λ_l / λ_L                                           (cost_ledger.CostLedger)
return the best observed top-level point, the posterior-mean minimiser and an optional
bounded HF refinement                                            (final_estimate)
```

The rooms of the loop: :mod:`~mfdi_core.bayes.objective_calls` (calls with time-outs, failures
as values), :mod:`~mfdi_core.bayes.cost_ledger` (λ_l and the spent budget),
:mod:`~mfdi_core.bayes.refit_schedule` (when θ is re-estimated),
:mod:`~mfdi_core.bayes.strategies` (one class per method behind one interface),
:mod:`~mfdi_core.bayes.stopping` (the stop rules), :mod:`~mfdi_core.bayes.final_estimate`
(plug-in estimate, Nelder–Mead refine) and :mod:`~mfdi_core.bayes.options` (the knobs).
This module wires them and keeps the record of the run.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from mfdi_core.bayes.cost_ledger import CostLedger
from mfdi_core.bayes.final_estimate import nelder_mead_refine, posterior_minimiser
from mfdi_core.bayes.mfgp import AR1MFGP
from mfdi_core.bayes.objective_calls import EvalOutcome, FatalObjectiveError, ObjectiveCalls
from mfdi_core.bayes.observations import Observations
from mfdi_core.bayes.options import SearchOptions, StopOptions, SurrogateOptions, route_keywords
from mfdi_core.bayes.refit_schedule import RefitSchedule
from mfdi_core.bayes.stopping import CONVERGED_REASONS, StopRules
from mfdi_core.bayes.strategies import STRATEGIES, Pick
from mfdi_core.sampling import latin_hypercube

METHODS = tuple(STRATEGIES)

__all__ = ["METHODS", "MFBO", "EvalOutcome", "FatalObjectiveError", "OptimizationResult",
           "SearchOptions", "StopOptions", "SurrogateOptions", "default_n_init"]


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
    seed:
        Seeds the initial designs, the acquisition search and the hyperparameter restarts.
    n_init:
        Initial LHS size per level (low → high); default :func:`default_n_init`.
    surrogate, search, stop:
        Option groups (:mod:`mfdi_core.bayes.options`); every field may also be given as a flat
        keyword (``noise_std``, ``fit_noise``, ``q``, ``target``, ``acq_tol``, ...), which
        overrides the group's value.
    timeout_s:
        Wall-time limit of one objective call (None: none).
    refine_evals:
        Calls of the Nelder–Mead refinement after the loop (0: none).
    callback:
        Called with every evaluation record as it is made.
    charge_decisions:
        Measured costs include the loop's mean decision time per chosen point, and the spent
        budget its decision time (:mod:`~mfdi_core.bayes.cost_ledger`); no effect with fixed
        ``costs``.
    """

    def __init__(self, objectives: Sequence[Callable[[np.ndarray], Any]], bounds: np.ndarray,
                 method: str = "nm-mfei", budget: float = 50.0,
                 costs: Sequence[float] | None = None, seed: int = 0,
                 n_init: Sequence[int] | None = None, *,
                 surrogate: SurrogateOptions | None = None, search: SearchOptions | None = None,
                 stop: StopOptions | None = None, timeout_s: float | None = None,
                 refine_evals: int = 0, callback: Callable[[dict[str, Any]], None] | None = None,
                 charge_decisions: bool = False, **options: Any) -> None:
        surrogate, search, stop = route_keywords(options, surrogate, search, stop)
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
        if not (np.isfinite(budget) and budget > 0):
            raise ValueError(f"budget must be a positive number, got {budget}")
        if len(objectives) < 1:
            raise ValueError("at least one objective (fidelity level) is required")
        if method != "ego" and len(objectives) < 2:
            raise ValueError(f"method {method!r} needs >= 2 fidelity levels, got {len(objectives)}")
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
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)
        self.n_init = self._initial_sizes(n_init)
        self.surrogate, self.search, self.stop = surrogate, search, stop
        self.refine_evals = int(refine_evals)
        self.callback = callback
        self.calls = ObjectiveCalls(self.objectives, timeout_s)
        self.ledger = CostLedger(self.L, self._fixed_costs(costs), charge_decisions)
        self.data = Observations(self.d, self.L)
        ns = np.broadcast_to(np.asarray(surrogate.noise_std, float), (len(objectives),))
        self.schedule = RefitSchedule(self.L, ns[-1:].copy() if method == "ego" else ns.copy(),
                                      surrogate, self.seed)
        self.strategy = STRATEGIES[method](self.L, self.d, search, self.rng,
                                           surrogate.y_transform)
        self.history: list[dict[str, Any]] = []
        self._t0 = 0.0

    def _fixed_costs(self, costs: Sequence[float] | None) -> np.ndarray | None:
        if costs is None:
            return None
        c = np.asarray(costs, float)
        c = c[-1:] if self.method == "ego" and len(c) == len(self.all_objectives) else c
        if c.shape != (self.L,) or np.any(~np.isfinite(c)) or np.any(c <= 0):
            raise ValueError(f"costs must be {self.L} positive numbers, got {costs}")
        return c

    def _initial_sizes(self, n_init: Sequence[int] | None) -> list[int]:
        sizes = list(default_n_init(self.d, self.L) if n_init is None else n_init)
        if self.method == "ego" and n_init is not None and len(sizes) == len(self.all_objectives):
            sizes = sizes[-1:]
        if len(sizes) != self.L or any(int(n) < 0 for n in sizes):
            raise ValueError(f"n_init must give {self.L} non-negative sizes, got {n_init}")
        return sizes

    # ------------------------------------------------------------------ views of the parts
    X = property(lambda self: self.data.X, lambda self, v: setattr(self.data, "X", v),
                 doc="Observed points (unit coordinates).")
    lev = property(lambda self: self.data.lev, lambda self, v: setattr(self.data, "lev", v),
                   doc="Level of each observed point.")
    y = property(lambda self: self.data.y, lambda self, v: setattr(self.data, "y", v),
                 doc="Observed values.")
    model = property(lambda self: self.schedule.model, doc="The current surrogate (or None).")
    theta = property(lambda self: self.schedule.theta, doc="Its hyperparameters (or None).")
    refit_growth = property(lambda self: self.surrogate.refit_growth)
    restart_growth = property(lambda self: self.surrogate.restart_growth)

    def costs(self) -> np.ndarray:
        """Current λ_l (:meth:`CostLedger.costs`)."""
        return self.ledger.costs()

    def spent(self) -> float:
        """Spent budget in HF-equivalent evaluations (:meth:`CostLedger.spent`)."""
        return self.ledger.spent()

    def best(self) -> tuple[np.ndarray, float] | None:
        """Best observed top-level point (unit coordinates) and value."""
        return self.data.best()

    def _select(self, model: AR1MFGP, iteration: int = 0) -> Pick:
        """One pick of the method for ``model`` (the loop's decision without the batch)."""
        return self.strategy.select(model, self.data, self.ledger.costs())

    # ------------------------------------------------------------------ evaluation
    def _to_obj(self, u: np.ndarray) -> np.ndarray:
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        return lo + np.clip(u, 0.0, 1.0) * (hi - lo)

    def _level_index(self, level: int) -> int:
        """Fidelity index in the caller's numbering (EGO uses only the top objective)."""
        return len(self.all_objectives) - 1 if self.method == "ego" else level

    def _evaluate(self, level: int, u: np.ndarray, phase: str, iteration: int,
                  loop_t0: float, acq: float | None = None) -> np.ndarray:
        """Call level ``level`` at the rows of ``u``, book it and record one entry per point."""
        x = self._to_obj(u)
        vals, errs, dt = self.calls(level, x)
        n = u.shape[0]
        ok = np.isfinite(vals)
        self.ledger.record_calls(level, n, int(np.sum(~ok)), dt)
        self.data.add(level, u, vals)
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

    # ------------------------------------------------------------------ run
    def run(self) -> OptimizationResult:
        """Run the loop until a stop rule fires; return an :class:`OptimizationResult`.

        BLAS is limited to one thread while the loop runs: the matrices are small (N ≲ a few
        hundred) and OpenBLAS thread wake-ups made every GP fit ~5× slower on this machine.
        """
        with threadpool_limits(limits=1, user_api="blas"):
            return self._run()

    def _run(self) -> OptimizationResult:
        self._t0 = time.perf_counter()
        for lv in range(self.L):
            n = int(self.n_init[lv])
            if n > 0:
                u = latin_hypercube(n, self.d, self.seed * 1000 + 17 * lv + 1)
                self._evaluate(lv, u, "init", 0, self._t0)
        rules = StopRules(self.stop, self.budget)
        iteration, overhead = 0, []
        while True:
            stop = "no_data" if len(self.data) == 0 else self._stop(rules, iteration)
            if stop is not None:
                break
            iteration += 1
            step = self._iterate(iteration, rules)
            if step is None:
                stop = "model_error"
                break
            overhead.append(step)
        result = self._result(stop, iteration, overhead)
        self._posterior_best(result, iteration + 1)
        if self.refine_evals > 0:
            self._refine(result)
        self.calls.close()
        result.elapsed_s = time.perf_counter() - self._t0
        return result

    def _stop(self, rules: StopRules, iteration: int) -> str | None:
        best = self.best()
        return rules.reason(None if best is None else best[1], self.spent(), iteration,
                            time.perf_counter() - self._t0)

    def _iterate(self, iteration: int, rules: StopRules) -> dict[str, Any] | None:
        """One iteration: model step, picks, evaluation; its overhead record (None: the
        surrogate could not be fitted)."""
        t_loop = time.perf_counter()
        try:
            model, model_step = self.schedule.model_for(self.data, iteration)
        except (np.linalg.LinAlgError, ValueError):
            return None
        t_fit = time.perf_counter()
        picks = self.strategy.select_batch(model, self.data, self.ledger.costs(), self.search.q)
        t_acq = time.perf_counter()
        self.ledger.record_decision(t_acq - t_loop, len(picks))
        rules.observe([p.ei_top for p in picks], self.data)
        step = {"n": float(len(self.data)), "fit_s": t_fit - t_loop, "acq_s": t_acq - t_fit,
                "model": model_step}
        for lv in sorted({p.level for p in picks}):
            us = np.vstack([p.u for p in picks if p.level == lv])
            acq = max(p.value for p in picks if p.level == lv)
            self._evaluate(lv, us, "search", iteration, t_loop, acq)
        return step

    def _result(self, stop: str, iteration: int, overhead: list[dict[str, Any]]
                ) -> OptimizationResult:
        best = self.best()
        n_all = len(self.all_objectives)
        evals = [0] * n_all
        failed = [0] * n_all
        costs = [float("nan")] * n_all
        for lv, c in enumerate(self.costs()):
            evals[self._level_index(lv)] = int(self.ledger.points_per_level[lv])
            failed[self._level_index(lv)] = int(self.ledger.failed_per_level[lv])
            costs[self._level_index(lv)] = float(c)
        return OptimizationResult(
            x=None if best is None else self._to_obj(best[0]),
            value=None if best is None else best[1], method=self.method,
            history=self.history, evaluations=evals, failed_evaluations=failed,
            model_cost_s=self.ledger.model_cost_s, elapsed_s=time.perf_counter() - self._t0,
            converged=stop in CONVERGED_REASONS, stop_reason=stop, budget=self.budget,
            spent=self.spent(), costs=costs, iterations=iteration, overhead=overhead)

    def _posterior_best(self, result: OptimizationResult, iteration: int) -> None:
        """Plug-in estimate (:func:`~mfdi_core.bayes.final_estimate.posterior_minimiser`);
        left unset with fewer than two top-level observations or a failed model."""
        top = self.data.top()
        if int(np.sum(top)) < 2:
            return
        try:
            model = self.schedule.model_for(self.data, iteration)[0]
            u, value = posterior_minimiser(model, self.data.X[top], self.L - 1)
        except (np.linalg.LinAlgError, ValueError):
            return
        result.posterior_x = self._to_obj(u)
        result.posterior_value = value

    def _refine(self, result: OptimizationResult) -> None:
        """Bounded Nelder–Mead on the top level from the incumbent, ``refine_evals`` calls."""
        best = self.best()
        if best is None:
            return
        n_before = len(self.history)

        def evaluate(u: np.ndarray) -> float:
            return self._evaluate(self.L - 1, u[None], "refine", result.iterations + 1,
                                  time.perf_counter())[0]

        nelder_mead_refine(evaluate, best[0], self.refine_evals)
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
