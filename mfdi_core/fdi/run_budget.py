"""The HF-run budget of one local-stage run: what is spent and what the answer keeps back.

:meth:`mfdi_core.fdi.local_stage.LocalStage.run` spends at most ``max_evals`` HF runs: the
screen of the starts and the coarse fits first, then fine fits, then the answer's closing
steps. Those closing steps — the polish, the replicate runs at the answer (its adequacy and
covariance) and the absent-fault check — are kept back from the fine fits so that every answer
gets them; a budget too small for them gives way to the fits, in that order
(:meth:`RunBudget.keep_back`).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RunBudget:
    """``total`` HF runs, ``spent`` so far, and what is kept back for the answer's ``polish``,
    its ``final`` replicate runs and its ``boundary`` (absent-fault) check."""

    total: int
    spent: int = 0
    polish: int = 0
    final: int = 0
    boundary: int = 0

    def spend(self, runs: int) -> None:
        """Count ``runs`` HF runs as spent."""
        self.spent += int(runs)

    @property
    def left(self) -> int:
        """Runs not spent yet."""
        return self.total - self.spent

    def affords(self, runs: int) -> bool:
        """Whether ``runs`` more runs stay within the total."""
        return self.spent + runs <= self.total

    @property
    def closing(self) -> int:
        """Runs kept back for the replicates at the answer and its absent-fault check."""
        return self.final + self.boundary

    def for_fits(self) -> int:
        """What a fine fit may spend: the runs left less everything kept back."""
        return self.left - self.closing - self.polish

    def for_polish(self) -> int:
        """What the answer's polish may spend: the runs left less the closing runs."""
        return self.left - self.closing

    def keep_back(self, polish: int, final: int, boundary: int, need: int,
                  final_floor: int) -> None:
        """Keep back ``polish``, ``final`` and ``boundary`` runs from the runs left, so long as
        one fine fit (``need`` runs) still fits; else drop the polish, then cut the replicates
        to ``final_floor`` (the adequacy's own), then the absent-fault check's reservation
        (that check then runs only if runs are left)."""
        if self.left - final - boundary - polish < need:  # a small budget: fits first
            polish = 0
        if self.left - final - boundary < need:
            final = min(final, final_floor)
        if self.left - final - boundary < need:
            boundary = 0
        self.polish, self.final, self.boundary = polish, final, boundary
