"""The EMA kernels as rewritten for speed: the same outputs as before, lane by lane.

The reference arrays ``data/ema_reference.npz`` were written by ``ema_reference.py`` with the
kernels of the commit before the rewrite (see that module for how to regenerate them).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ema_reference  # noqa: E402

from mfdi_core.ema import simulate  # noqa: E402

REFERENCE = Path(__file__).resolve().parent / "data" / "ema_reference.npz"
#: Equality to the previous kernel [A, rad, N·m]: rounding-level changes (reciprocals, the
#: revolution counter, the rotated eccentricity angle) leave the switching pattern as it was.
PREVIOUS_KERNEL_TOL = 1e-9


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as data:
        return {key: data[key] for key in data.files}


@pytest.mark.parametrize("case", ema_reference.CASES, ids=[c[0] for c in ema_reference.CASES])
def test_scalar_kernel_equals_previous_kernel(case: tuple, reference: dict) -> None:
    res = ema_reference.run_case(case)
    for sig in ema_reference.SIGNALS:
        value = getattr(res, sig)
        key = f"{case[0]}/{sig}"
        if value is None:
            assert key not in reference
            continue
        err = float(np.max(np.abs(value - reference[key])))
        print(f"{case[0]} {sig}: max |new - previous| = {err:.2e}")
        assert err <= PREVIOUS_KERNEL_TOL, (case[0], sig, err)
    previous = reference[f"{case[0]}/diagnostics"]      # the fields of the previous kernel
    diag = np.array(list(res.diagnostics.values()))[:len(previous)]
    np.testing.assert_allclose(diag, previous, rtol=1e-9, atol=0.0)
    assert res.diagnostics["energy_device_j"] == 0.0       # ideal switches by default


@pytest.mark.parametrize("fidelity", ["hf", "lf"])
def test_diagnostics_are_computed_only_when_asked_for_and_keep_the_signals(fidelity: str) -> None:
    k = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.3])
    full = simulate(k, fidelity=fidelity, realisation=2, diagnostics=True)
    lean = simulate(k, fidelity=fidelity, realisation=2)
    assert lean.diagnostics == {} and full.diagnostics["energy_in_j"] > 10.0
    assert np.array_equal(lean.current, full.current)
    assert np.array_equal(lean.position, full.position)
    assert np.array_equal(lean.motor_torque, full.motor_torque)
    if fidelity == "hf":
        assert np.array_equal(lean.phase_currents, full.phase_currents)


def _lane_rows() -> tuple[np.ndarray, list[int]]:
    """11 runs (one full group of lanes and one padded group of 3) of different k and r."""
    from mfdi_core.sampling import scaled_lhs
    K = scaled_lhs(11, seed=5)
    K[0] = 0.0
    return K, list(range(11))


@pytest.mark.parametrize("variant", ["ideal_speed", "hall_observer", "drive_as_built"])
def test_each_lane_equals_the_scalar_run(variant: str) -> None:
    import dataclasses

    from mfdi_core.ema import default_parameters, simulate_batch
    from mfdi_core.ema.kernels_batch import LANES
    params = default_parameters()
    if variant == "hall_observer":
        params = dataclasses.replace(params, hall_speed=1.0, hall_gain_d=0.2)
    if variant == "drive_as_built":
        params = dataclasses.replace(params, comparator_period=1e-5, device_drop=2.0)
    K, reals = _lane_rows()
    assert K.shape[0] > LANES
    batch = simulate_batch(K, params=params, workers=1, realisations=reals, diagnostics=True)
    worst = 0.0
    for row, r, lane in zip(K, reals, batch, strict=True):
        one = simulate(row, params=params, realisation=r, diagnostics=True)
        assert lane.realisation == r and np.array_equal(lane.k, one.k)
        for sig in ("current", "phase_currents", "position", "motor_torque"):
            err = float(np.max(np.abs(getattr(lane, sig) - getattr(one, sig))))
            worst = max(worst, err)
            assert err <= PREVIOUS_KERNEL_TOL, (r, sig, err)
        np.testing.assert_allclose(list(lane.diagnostics.values()),
                                   list(one.diagnostics.values()), rtol=1e-9)
    print(f"{variant}: worst |lane - scalar| = {worst:.2e}")


def test_batch_diagnostics_only_when_asked() -> None:
    from mfdi_core.ema import simulate_batch
    K, reals = _lane_rows()
    lean = simulate_batch(K[:4], workers=1, realisations=reals[:4])
    full = simulate_batch(K[:4], workers=1, realisations=reals[:4], diagnostics=True)
    for a, b in zip(lean, full, strict=True):
        assert a.diagnostics == {} and b.diagnostics["energy_in_j"] > 10.0
        assert np.array_equal(a.current, b.current)


def test_batch_kernel_records_the_digest_of_the_helpers_it_compiles_in() -> None:
    """An edit of a shared helper must change kernels_batch.py too (else its cache is stale)."""
    from mfdi_core.ema import kernels_batch
    assert kernels_batch.shared_helpers_digest() == kernels_batch.SHARED_HELPERS_DIGEST
    kernels_batch.check_shared_helpers()
    with pytest.raises(RuntimeError, match="SHARED_HELPERS_DIGEST = \"[0-9a-f]{16}\""):
        kernels_batch.check_shared_helpers("0" * 16)
