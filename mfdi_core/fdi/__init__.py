"""The inference room: from a reference compressed signal to a fault estimate.

* :class:`Diagnoser`, :class:`DiagnosisResult`, :func:`in_process_models` — the facade
  (``diagnoser.py``; seed paper §III.B, eq. 7).
* ``identifiability.py`` — noise model, Jacobian of the expected signal, Fisher information,
  Cramér–Rao bound; ``local_stage.py`` — the Gauss–Newton local stage with its covariance.
* ``discrepancy.py`` — δ and the campaign metrics (paper eqs 7, 22–23).
* ``campaign.py`` — numerical campaigns over scaled-LHS faults; ``commands.py`` — the
  ``identify`` and ``campaign`` sub-commands.
"""
from __future__ import annotations

from mfdi_core.fdi.diagnoser import (
    LOCAL_OBSERVATIONS,
    Diagnoser,
    DiagnosisResult,
    InProcessModel,
    ModelMismatchError,
    fault_names,
    in_process_local_stage,
    in_process_models,
    local_observation,
)

__all__ = ["Diagnoser", "DiagnosisResult", "InProcessModel", "ModelMismatchError",
           "LOCAL_OBSERVATIONS", "fault_names", "in_process_local_stage", "in_process_models",
           "local_observation"]
