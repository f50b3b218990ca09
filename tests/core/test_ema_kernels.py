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
    diag = np.array(list(res.diagnostics.values()))
    np.testing.assert_allclose(diag, reference[f"{case[0]}/diagnostics"], rtol=1e-9, atol=0.0)


@pytest.mark.parametrize("fidelity", ["hf", "lf"])
def test_diagnostics_off_keeps_the_signals(fidelity: str) -> None:
    k = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.3])
    full = simulate(k, fidelity=fidelity, realisation=2)
    lean = simulate(k, fidelity=fidelity, realisation=2, diagnostics=False)
    assert lean.diagnostics == {} and full.diagnostics["energy_in_j"] > 10.0
    assert np.array_equal(lean.current, full.current)
    assert np.array_equal(lean.position, full.position)
    assert np.array_equal(lean.motor_torque, full.motor_torque)
    if fidelity == "hf":
        assert np.array_equal(lean.phase_currents, full.phase_currents)
