"""The model-adequacy status names the channel the model fails (mfdi_ros.diagnosis_statuses).

adequacy_summary is what the diagnosis node's ``"<prefix>: model adequacy"`` status shows; its
inputs are a diagnosis result's adequacy (mfdi_core.fdi.diagnoser: ``adequacy["channels"]``,
one entry per channel from mfdi_core.fdi.fit_covariance.channel_adequacy).
"""
from __future__ import annotations

import numpy as np
from scipy import stats

from mfdi_core.fdi import alarm
from mfdi_core.fdi.fit_covariance import channel_adequacy
from mfdi_ros.diagnosis_statuses import adequacy_summary, failing_channels

P_MIN = 1e-3
NAMES = ["current"] * 1200 + ["phase_a"] * 1200 + ["phase_b"] * 1200


def _adequacy(scale: dict[str, float]) -> dict:
    """A fit's adequacy whose channels are ``scale`` times their noise level (variance)."""
    rng = np.random.default_rng(2)
    terms = rng.chisquare(1, len(NAMES))
    for i, c in enumerate(NAMES):
        terms[i] *= scale.get(c, 1.0)
    chi2, dof = float(terms.sum()), len(NAMES) - 7
    return {"chi2": chi2, "dof": dof, "chi2_ratio": chi2 / dof,
            "p_value": float(stats.chi2.sf(chi2, dof)),
            "channels": channel_adequacy(terms, NAMES)}


def test_a_failing_phase_is_named_worst_first():
    a = _adequacy({"phase_a": 12.0, "phase_b": 3.0})
    assert failing_channels(a, P_MIN) == ["phase_a", "phase_b"]
    level, text = adequacy_summary(a, P_MIN, local_stage_ran=True)
    assert level == alarm.WARN
    assert "not explained by the noise model" in text
    assert "failing channels: phase_a 1" in text and "phase_b 3" in text
    assert "current" not in text.split("failing channels:")[1]


def test_one_channel_failing_warns_even_when_the_whole_fit_passes():
    a = _adequacy({"phase_b": 1.25})     # 1200 values 25 % above their noise
    a["p_value"] = 0.01                  # the whole fit's test passes at P_MIN
    level, text = adequacy_summary(a, P_MIN, local_stage_ran=True)
    assert a["channels"]["phase_b"]["p_value"] < P_MIN
    ratio = a["channels"]["phase_b"]["chi2_ratio"]
    assert level == alarm.WARN and f"failing channel: phase_b {ratio:.3g}" in text
    assert "but a channel is not explained" in text


def test_explained_channels_and_the_unknown_cases():
    a = _adequacy({})
    assert failing_channels(a, P_MIN) == []
    level, text = adequacy_summary(a, P_MIN, local_stage_ran=True)
    assert level == alarm.OK and "failing" not in text and text.startswith("chi2/nu = ")
    # a result without channels (a map-value local stage) reads as before
    level, text = adequacy_summary({k: a[k] for k in ("chi2_ratio", "p_value")}, P_MIN, True)
    assert level == alarm.OK and "failing" not in text
    level, text = adequacy_summary(None, P_MIN, local_stage_ran=False)
    assert level == alarm.OK and "no local stage" in text
    level, text = adequacy_summary({"p_value": None}, P_MIN, True, "budget")
    assert level == alarm.WARN and "could not measure" in text and "budget" in text
