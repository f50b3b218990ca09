"""The alarm rule (mfdi_core.fdi.alarm): point estimate, lower 95 % bound, identifiability."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mfdi_core.fdi.alarm import (
    ERROR,
    OK,
    WARN,
    Z95,
    FaultAlarm,
    adequacy_level,
    fault_alarms,
    interval_95,
    threshold_level,
)

WARN_T = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0]
ERROR_T = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0]


def test_z95_is_the_two_sided_95_percent_quantile():
    assert 0.5 * math.erfc(Z95 / math.sqrt(2.0)) == pytest.approx(0.025, abs=1e-12)


def test_threshold_level_boundaries_are_inclusive():
    assert threshold_level(0.0999, 0.1, 0.5) == OK
    assert threshold_level(0.1, 0.1, 0.5) == WARN
    assert threshold_level(0.5, 0.1, 0.5) == ERROR
    assert threshold_level(1.0, 2.0, 2.0) == OK  # a threshold above 1 never fires


def test_point_estimate_rule_without_uncertainty():
    k = [0.30, 0.05, 0.70, 0.0, 0.1, 0.0, 0.9]
    for k_std in (None, []):
        got = fault_alarms(k, WARN_T, ERROR_T, max_interval_width=0.5, k_std=k_std)
        assert [a.level for a in got] == [WARN, OK, ERROR, OK, WARN, OK, OK]
        assert all(a.identifiable for a in got)


def test_interval_rule_uses_the_lower_bound():
    k = [0.30, 0.15, 0.70, 0.40, 0.00, 0.05, 0.5]
    sd = [0.05, 0.05, 0.05, float("nan"), 0.01, 0.20, 0.4]
    got = fault_alarms(k, WARN_T, ERROR_T, max_interval_width=0.5, k_std=sd)
    # friction: 0.30 - 1.96*0.05 = 0.202 >= 0.1; backlash: point 0.15 >= 0.1 but bound 0.052
    # below; sc_a: 0.602 >= 0.5; sc_b: sd unknown; eccentricity: 0.78 wide > 0.5
    assert got == [FaultAlarm(WARN, True), FaultAlarm(OK, True), FaultAlarm(ERROR, True),
                   FaultAlarm(OK, False), FaultAlarm(OK, True), FaultAlarm(OK, False),
                   FaultAlarm(OK, False)]


def test_wide_interval_whose_lower_bound_clears_a_threshold_still_raises():
    got = fault_alarms([0.9] + [0.0] * 6, WARN_T, ERROR_T, max_interval_width=0.5,
                       k_std=[0.2] + [0.01] * 6)
    assert got[0] == FaultAlarm(ERROR, False)  # 0.9 - 0.39 = 0.51 >= 0.5, 0.78 wide


def test_given_lower_bound_replaces_the_computed_one():
    k, sd = [0.3] + [0.0] * 6, [0.05] * 7
    low = [0.6] + [0.0] * 6
    assert fault_alarms(k, WARN_T, ERROR_T, max_interval_width=0.5, k_std=sd,
                        k_low=low)[0].level == ERROR
    assert fault_alarms(k, WARN_T, ERROR_T, max_interval_width=0.5, k_std=sd,
                        k_low=[])[0].level == WARN


def test_interval_95_clips_to_the_unit_interval():
    low, high = interval_95([0.02, 0.99], [0.05, 0.05])
    np.testing.assert_allclose(low, [0.0, 0.99 - Z95 * 0.05])
    np.testing.assert_allclose(high, [0.02 + Z95 * 0.05, 1.0])
    low, high = interval_95([0.5], [0.1], k_low=[0.1], k_high=[0.9])
    assert (low[0], high[0]) == (0.1, 0.9)


@pytest.mark.parametrize("warn, error, k_std", [
    (WARN_T[:6], ERROR_T, None),
    (WARN_T, ERROR_T[:5], None),
    (WARN_T, ERROR_T, [0.1] * 3),
])
def test_mismatched_lengths_are_refused(warn, error, k_std):
    with pytest.raises(ValueError, match="fault modes"):
        fault_alarms([0.1] * 7, warn, error, max_interval_width=0.5, k_std=k_std)


def test_adequacy_level():
    assert adequacy_level(float("nan"), 1e-3, local_stage_ran=False) == OK
    assert adequacy_level(float("nan"), 1e-3) == WARN
    assert adequacy_level(1e-6, 1e-3) == WARN
    assert adequacy_level(0.2, 1e-3) == OK
    assert adequacy_level(1e-6, 0.0) == OK
