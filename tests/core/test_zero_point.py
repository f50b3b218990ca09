"""The unit's zero of the fault laws: an exact reparametrisation of friction and backlash, its
uncertainty carried into every estimate, and what a diagnosis result reports with it."""
from __future__ import annotations

import re
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from mfdi_core.ema.faults import physical_parameters
from mfdi_core.ema.params import default_parameters
from mfdi_core.fdi.zero_point import FaultZeroPoint

P = default_parameters()


def _zero(friction=0.01, backlash=0.03, sd_f=0.004, sd_b=0.006) -> FaultZeroPoint:
    return FaultZeroPoint(zero={"friction": friction, "backlash": backlash},
                          sd={"friction": sd_f, "backlash": sd_b},
                          friction_gain=P.friction_gain)


def test_the_unit_k_is_the_same_physics_as_the_model_k():
    """The model's k with its anchors FS0, BL0 and the unit's k with the anchors moved to the
    zero point (friction scaled by 1 + a_f z1; backlash BL0 + z2 (BLmax − BL0) with the design's
    span) give the same friction and backlash."""
    zp = _zero(friction=0.012, backlash=0.034)
    shift = 0.034 * (P.backlash_max - P.backlash0)
    unit = replace(P, fs0=P.fs0 * (1 + P.friction_gain * 0.012),
                   fd0=P.fd0 * (1 + P.friction_gain * 0.012),
                   backlash0=P.backlash0 + shift, backlash_max=P.backlash_max + shift)
    rng = np.random.default_rng(3)
    for _ in range(20):
        k = rng.uniform(0.05, 0.95, 7)
        ku = zp.unit_k(k)
        a, b = physical_parameters(k, P), physical_parameters(ku, unit)
        assert a.fs == pytest.approx(b.fs, rel=1e-12)
        assert a.fd == pytest.approx(b.fd, rel=1e-12)
        assert a.backlash == pytest.approx(b.backlash, rel=1e-12)
        assert np.array_equal(ku[2:], k[2:])        # short circuits, eccentricity: not moved
        np.testing.assert_allclose(zp.model_k(ku), k, rtol=0, atol=1e-12)   # the inverse


def test_the_sd_carries_the_zero_points_uncertainty_as_a_monte_carlo_does():
    zp = _zero(friction=0.02, backlash=0.03, sd_f=0.005, sd_b=0.007)
    k = np.array([0.6, 0.3, 0.1, 0, 0, 0.2, 0.4])
    sd = np.array([0.004, 0.002, 0.02, 0.02, 0.02, 0.05, 0.05])
    rng = np.random.default_rng(7)
    n = 200_000
    ks = k + sd * rng.normal(size=(n, 7))
    zf = zp.zero["friction"] + zp.sd["friction"] * rng.normal(size=n)
    zb = zp.zero["backlash"] + zp.sd["backlash"] * rng.normal(size=n)
    a = P.friction_gain
    mc_f = (ks[:, 0] - zf) / (1 + a * zf)
    mc_b = ks[:, 1] - zb
    got = zp.unit_sd(k, sd)
    assert got[0] == pytest.approx(mc_f.std(), rel=0.03)
    assert got[1] == pytest.approx(mc_b.std(), rel=0.02)
    assert np.array_equal(got[2:], sd[2:])
    # the friction term grows with the fault (the scale of FS0), the backlash term does not
    small, large = zp.unit_sd([0.05, 0.1, 0, 0, 0, 0, 0], np.zeros(7)), \
        zp.unit_sd([0.9, 0.9, 0, 0, 0, 0, 0], np.zeros(7))
    assert large[0] > 5 * small[0] and large[1] == small[1] == zp.sd["backlash"]


def test_a_diagnosis_result_is_moved_to_the_unit_zero_and_keeps_the_model_k():
    zp = _zero(friction=0.01, backlash=0.03)
    k = np.array([0.5, 0.02, 0.3, 0.0, 0.0, 0.1, 0.25])
    sd = np.array([0.003, 0.001, 0.02, 0.02, 0.02, 0.04, 0.05])
    low = np.array([0.494, 0.0, 0.26, 0.0, 0.0, 0.02, 0.15])
    high = np.array([0.506, 0.022, 0.34, 0.04, 0.04, 0.18, 0.35])
    res = SimpleNamespace(k=k.copy(), k_std=sd.copy(), k_low=low.copy(), k_high=high.copy())
    zp.apply(res)
    assert np.array_equal(res.model_k, k) and np.array_equal(res.model_k_std, sd)
    assert res.k[0] == pytest.approx((0.5 - 0.01) / (1 + P.friction_gain * 0.01))
    assert res.k[1] == 0.0                      # below the unit's zero: clipped to healthy
    assert res.k_low[1] == 0.0 and res.k_high[1] < 0.03
    assert res.k_low[0] < res.k[0] < res.k_high[0] and res.k_std[0] > sd[0] / 1.1
    assert np.array_equal(res.k[2:], k[2:]) and np.array_equal(res.k_low[2:], low[2:])
    assert res.zero_point["zero"] == {"friction": 0.01, "backlash": 0.03}
    empty = SimpleNamespace(k=k.copy(), k_std=None, k_low=None, k_high=None)
    zp.apply(empty)                             # the global stage alone: nothing to move
    assert np.array_equal(empty.k, k) and not hasattr(empty, "model_k")


def test_round_trip_and_bad_zero_points():
    zp = _zero()
    assert FaultZeroPoint.from_dict(zp.to_dict()) == zp
    assert "backlash 0.0300 ± 0.0060" in zp.summary()
    with pytest.raises(ValueError, match="only friction, backlash"):
        FaultZeroPoint(zero={"short_circuit_a": 0.1}, sd={"short_circuit_a": 0.1},
                       friction_gain=9.0)
    with pytest.raises(ValueError, match="not in \\[0, 1\\)"):
        FaultZeroPoint(zero={"backlash": 1.0}, sd={"backlash": 0.1}, friction_gain=9.0)
    with pytest.raises(ValueError, match="finite sd"):
        FaultZeroPoint(zero={"backlash": 0.1}, sd={}, friction_gain=9.0)
    est = FaultZeroPoint.from_estimate([0.001, 0.027, 0, 0, 0, 0.1, 0.3],
                                       [0.009, 0.006, 0.1, 0.1, 0.1, 1, 0.1], 9.0)
    assert est.zero == {"friction": 0.001, "backlash": 0.027}
    assert est.sd == {"friction": 0.009, "backlash": 0.006}


def test_a_bag_diagnosis_reports_the_unit_k_and_the_fit_is_the_models():
    """The zero point moves only the answer: the fit (the model's k) is the one without it,
    friction and backlash are reported against the unit's zero with the zero's sd added."""
    from mfdi_core.bags.diagnosis import diagnose_bag

    zp = _zero(friction=0.02, backlash=0.05, sd_f=0.004, sd_b=0.01)
    kw = dict(costs=(0.07, 0.6), budget=6, local_budget=300)
    plain = diagnose_bag("bags/friction_backlash", **kw).results[0]
    moved = diagnose_bag("bags/friction_backlash", zero_point=zp, **kw).results[0]
    assert plain["model_k"] is None and plain["zero_point"] is None
    assert moved["model_k"] == pytest.approx(plain["k"], abs=1e-12)
    assert moved["model_k_std"] == pytest.approx(plain["k_std"], abs=1e-12)
    want = zp.unit_k(plain["k"])
    assert moved["k"][0] == pytest.approx(want[0]) and moved["k"][1] == pytest.approx(want[1])
    assert moved["k"][0] < plain["k"][0] and moved["k"][1] < plain["k"][1]
    assert moved["k_std"][1] == pytest.approx(np.hypot(plain["k_std"][1], 0.01))
    assert moved["k"][2:] == plain["k"][2:] and moved["k_std"][2:] == plain["k_std"][2:]
    assert moved["zero_point"]["zero"]["backlash"] == 0.05


def test_a_malformed_zero_point_in_a_side_car_is_named_with_its_file(tmp_path, capsys):
    """A side-car whose zero point is out of range or incomplete: the unit is refused with the
    side-car's path and the reason (diagnose exits 2 with one line); nothing else breaks."""
    import json
    import shutil

    from mfdi_core.cli import main
    from mfdi_core.fdi.unit import load_unit, unit_files

    src = unit_files("config/units/bench_unit.yaml")
    dst = unit_files(tmp_path / "unit.yaml")
    shutil.copy("config/units/bench_unit.yaml", tmp_path / "unit.yaml")
    shutil.copy(src["map"], dst["map"])
    side = json.loads(src["calibration"].read_text(encoding="utf-8"))
    for bad, why in (({"zero": {"backlash": 1.5}, "sd": {"backlash": 0.01},
                       "friction_gain": 9.0}, "not in [0, 1)"),
                     ({"zero": {"backlash": 0.02}}, "missing or malformed entry")):
        side["zero_point"] = bad
        dst["calibration"].write_text(json.dumps(side), encoding="utf-8")
        with pytest.raises(ValueError, match=re.escape(why)) as exc:
            load_unit(tmp_path / "unit.yaml")
        assert str(dst["calibration"]) in str(exc.value)
        rc = main(["diagnose", "--bag", "bags/nominal", "--params", str(tmp_path / "unit.yaml"),
                   "--local", "none", "--budget", "3", "--costs", "0.01,0.1"])
        err = capsys.readouterr().err
        assert rc == 2 and why in err and len(err.strip().splitlines()) == 1, err
    side["zero_point"] = _zero().to_dict()              # a good one loads
    dst["calibration"].write_text(json.dumps(side), encoding="utf-8")
    assert load_unit(tmp_path / "unit.yaml").zero_point == _zero()
