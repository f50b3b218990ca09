"""Fit coordinates (eccentricity as a Cartesian pair) and the angular error of k7."""
from __future__ import annotations

import numpy as np

from mfdi_core.fdi.campaign import error_metrics
from mfdi_core.fdi.fit_coordinates import (
    circular_difference,
    covariance_to_fault,
    fault_jacobian,
    to_fault,
    to_fit,
)


def test_round_trip_and_the_unit_box():
    rng = np.random.default_rng(1)
    k = rng.random((200, 7))
    u = to_fit(k)
    assert np.all((u >= 0.0) & (u <= 1.0))
    np.testing.assert_allclose(to_fault(u), k, atol=1e-12)
    # the corners of the u box lie outside the disc: the radius saturates at k6 = 1
    corner = to_fault(np.array([0.2, 0.1, 0.0, 0.0, 0.0, 1.0, 1.0]))
    assert corner[5] == 1.0 and abs(corner[6] - 0.125) < 1e-12
    # an absent eccentricity has the centre of the box, whatever its phase
    np.testing.assert_allclose(to_fit([0.1, 0, 0, 0, 0, 0.0, 0.37])[5:], [0.5, 0.5])


def test_fault_jacobian_is_the_derivative_of_to_fault():
    u = to_fit(np.array([0.3, 0.1, 0.2, 0.0, 0.05, 0.4, 0.8]))
    h = 1e-6
    num = np.column_stack([(to_fault(u + h * e) - to_fault(u - h * e)) / (2 * h)
                           for e in np.eye(7)])
    np.testing.assert_allclose(fault_jacobian(u), num, rtol=1e-6, atol=1e-8)


def test_delta_method_phase_sd_grows_as_the_amplitude_shrinks():
    cov_u = np.eye(7) * 1e-4
    sds = [np.sqrt(np.diag(covariance_to_fault(to_fit([0, 0, 0, 0, 0, a, 0.3]), cov_u)))
           for a in (0.8, 0.4, 0.1)]
    amp = [s[5] for s in sds]
    phase = [s[6] for s in sds]
    np.testing.assert_allclose(amp, 2e-2, rtol=1e-9)  # k6 = 2 r, isotropic in (u6, u7)
    assert phase[0] < phase[1] < phase[2]
    np.testing.assert_allclose(phase[0] * 0.8, phase[2] * 0.1, rtol=1e-9)


def test_phase_error_and_coverage_are_angular():
    k_true = np.array([0.3, 0.1, 0.2, 0.0, 0.05, 0.4, 0.99])
    k_est = np.array([0.3, 0.1, 0.2, 0.0, 0.05, 0.4, 0.01])
    np.testing.assert_allclose(circular_difference(k_est, k_true)[6], 0.02, atol=1e-12)
    m = error_metrics(k_true, k_est, np.full(7, 0.02), None)
    assert abs(m["abs_error"][6] - 0.02) < 1e-12
    assert m["covered"][6]  # 0.99 lies on the arc 0.01 ± 0.039 (mod 1)
    far = error_metrics(k_true, k_est + np.r_[np.zeros(6), 0.3], np.full(7, 0.02), None)
    assert not far["covered"][6]
