"""The inference room: from a reference compressed signal to a fault estimate.

* :class:`Diagnoser`, :class:`DiagnosisResult`, :func:`in_process_models` — the facade
  (``diagnoser.py``; seed paper §III.B, eq. 7).
* ``identifiability.py`` — Fisher information and the Cramér–Rao bound (the noise model and
  the Jacobian of the expected signal live below, in ``mfdi_core.ema``).
* ``local_stage.py`` — the local stage, orchestrating ``gauss_newton.py`` (the bounded
  Gauss–Newton fit), ``fit_covariance.py`` (covariance and adequacy) and ``run_budget.py``.
* ``calibration.py`` — unit calibration from healthy runs (``parameter_model.py``,
  ``parameter_selection.py``, ``parameter_fit.py``); ``unit.py`` — a unit's files.
* ``discrepancy.py`` — δ and the campaign metrics (paper eqs 7, 22–23).
* ``campaign.py`` — numerical campaigns over scaled-LHS faults, ``campaign_report.py`` their
  summary, table and figures; ``commands.py`` — the ``identify``, ``campaign``,
  ``identifiability`` and ``plot-campaign`` sub-commands.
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
