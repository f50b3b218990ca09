"""The cost ledger of a run: what each level's points cost and how much budget is spent.

Budget accounting [A] (docs/mfbo.md §3.6 item 7): cost in **HF-equivalent** units,

    spent = Σ_i λ_{l_i} / λ_L

over every evaluation *including the initial design and failed calls*. λ_l is the measured wall
time per point of level l (running mean over all its calls; levels not yet called take the
largest measured λ, 1.0 before any call) unless fixed costs override it; the spent budget is
recomputed from the current λ estimates.

With ``charge_decisions`` the loop's own time (model update and acquisition search) is a cost
too: λ_l = m_l + d̄, m_l the model time per level-l point and d̄ the mean decision time per point
chosen (the same for every level: the decision does not depend on the level it picks), which is
the wall time one more level-l point costs; and spent = (Σ model time + Σ decision time) / λ_L,
the wall time so far in HF-equivalent points. It matters where the models are as fast as the
decision (LF ≈ 5 ms, HF ≈ 45 ms, one NM-MFEI decision ≈ 30–50 ms here), and is negligible in the
paper's regime (HF ≈ 100× slower than real time), where λ_l is the model time alone [A].
"""
from __future__ import annotations

import numpy as np


class CostLedger:
    """Model time and points per level, decision time, and the spent budget derived from them."""

    def __init__(self, n_levels: int, fixed_costs: np.ndarray | None = None,
                 charge_decisions: bool = False) -> None:
        self.n_levels = int(n_levels)
        self.fixed_costs = fixed_costs
        self.charge_decisions = bool(charge_decisions)
        self.time_per_level = np.zeros(self.n_levels)
        self.points_per_level = np.zeros(self.n_levels, int)
        self.failed_per_level = np.zeros(self.n_levels, int)
        self.model_cost_s = 0.0
        self.decision_s = 0.0           # loop time of the iterations (update + acquisition)
        self.decision_points = 0        # points those iterations chose

    def record_calls(self, level: int, n_points: int, n_failed: int, wall_s: float) -> None:
        """One objective call of ``n_points`` points at ``level`` that took ``wall_s``."""
        self.time_per_level[level] += wall_s
        self.points_per_level[level] += n_points
        self.model_cost_s += wall_s
        self.failed_per_level[level] += n_failed

    def record_decision(self, wall_s: float, n_points: int) -> None:
        """One iteration's model step and acquisition search, which chose ``n_points``."""
        self.decision_s += wall_s
        self.decision_points += n_points

    def costs(self) -> np.ndarray:
        """Current λ_l: fixed, or the running mean wall time per point (1.0 before any call)."""
        if self.fixed_costs is not None:
            return self.fixed_costs
        lam = np.where(self.points_per_level > 0,
                       self.time_per_level / np.maximum(self.points_per_level, 1), np.nan)
        if np.all(np.isnan(lam)):
            return np.ones(self.n_levels)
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
