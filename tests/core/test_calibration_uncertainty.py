"""The unit calibration's uncertainty in a diagnosis's covariance (mfdi_core.fdi.
calibration_uncertainty): the side-car's Cov_θ, the first-order propagation G Cov_θ Gᵀ checked
against a refit over drawn parameters, the measured J_θ's noise taken out, the side-car it
comes from, and the CLI that applies it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mfdi_core.ema.params import default_parameters
from mfdi_core.fdi.calibration_uncertainty import (
    CalibrationShare,
    CalibrationUncertainty,
    propagated_covariance,
)


def _side_car() -> dict:
    cal = {n: {"nominal": v, "relative_sd": sd, "value": v}
           for n, v, sd in (("ke0", 0.2, 0.001), ("kt", 1.5e5, 0.02), ("cu", 10.0, 0.04))}
    return {"calibrated": cal,
            "correlation": [[1.0, 0.5, 0.0], [0.5, 1.0, -0.2], [0.0, -0.2, 1.0]],
            "selection": {"kept": ["ke0", "kt"],
                          "dropped": {"cu": "added back by the score test", "r0": "sd"},
                          "rel_crlb_sd_all": {"r0": 0.01, "cm": 0.03, "ke0": 0.001}},
            "left_nominal": {"r0": "relative Cramér–Rao sd 0.01", "cm": "..."}}


def test_the_side_cars_covariance_calibrated_then_left_at_design():
    params = default_parameters()
    cu = CalibrationUncertainty.from_side_car(_side_car(), params)
    assert cu.names == ("ke0", "kt", "cu", "r0", "cm") and cu.calibrated == 3
    assert cu.nominal == (0.2, 1.5e5, 10.0, params.r0, params.cm)
    sd = np.array([0.001, 0.02, 0.04])
    np.testing.assert_allclose(cu.covariance[:3, :3], sd[:, None] * np.array(
        _side_car()["correlation"]) * sd[None, :])
    np.testing.assert_allclose(cu.covariance[3:, 3:], np.diag([0.01 ** 2, 0.03 ** 2]))
    assert not np.any(cu.covariance[:3, 3:])
    d = json.loads(json.dumps(cu.to_dict()))
    assert d["calibrated"] == {"ke0": 0.001, "kt": 0.02, "cu": 0.04}
    assert d["left_at_design"] == {"r0": 0.01, "cm": 0.03}
    assert CalibrationUncertainty.from_side_car({"calibrated": {}}, params) is None
    bad = _side_car() | {"correlation": [[1.0]]}
    with pytest.raises(ValueError, match="correlation"):
        CalibrationUncertainty.from_side_car(bad, params)


def _linear(n: int = 300, m: int = 4, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    A = np.array([np.sin((i + 1) * np.pi * t) for i in range(7)]).T     # J_k, n × 7
    C = 0.5 * rng.normal(size=(n, m)) + np.array([np.cos((j + 2) * t) for j in range(m)]).T
    L = rng.normal(size=(m, m)) * 0.02
    return A, C, L @ L.T + np.diag(np.full(m, 0.01 ** 2))


def test_the_propagation_is_the_refits_spread_over_drawn_parameters():
    """μ(k, θ) = A k + C θ: a fit that takes θ = 0 for a unit at θ ~ N(0, Cov_θ) moves by
    (AᵀA)⁻¹Aᵀ C θ; the spread of those refits over drawn θ is G Cov_θ Gᵀ."""
    A, C, cov_t = _linear()
    got = propagated_covariance(A, np.ones(len(A)), None, C, cov_t, None, 6, 0.03)
    rng = np.random.default_rng(5)
    theta = rng.multivariate_normal(np.zeros(len(cov_t)), cov_t, size=4000)
    k_true = np.full(7, 0.3)
    y = (A @ k_true)[None] + theta @ C.T                  # the unit at its own θ
    k_hat = np.linalg.lstsq(A, y.T, rcond=None)[0].T      # the fit at θ̂ = 0
    np.testing.assert_allclose(np.diag(got), np.diag(np.cov(k_hat.T)), rtol=0.08)
    assert np.all(np.linalg.eigvalsh(got) >= -1e-15)


def test_the_measured_j_thetas_noise_is_taken_out():
    """J_θ measured as central differences of R-run means carries noise of variance
    2 σ_sw²/(R (2h)²); uncorrected it inflates G Cov_θ Gᵀ, corrected its mean is the noise-free
    value to within the draws' scatter and the floor at 0 of a variance."""
    A, C, cov_t = _linear(seed=1)
    R, h, sw = 6, 0.03, np.full(len(A), 0.15 ** 2)
    clean = np.diag(propagated_covariance(A, np.ones(len(A)), None, C, cov_t, None, R, h))
    rng = np.random.default_rng(2)
    s = np.sqrt(2 * sw / (R * (2 * h) ** 2))
    raw, fixed = [], []
    for _ in range(300):
        Jt = C + rng.normal(size=C.shape) * s[:, None]
        raw.append(np.diag(propagated_covariance(A, np.ones(len(A)), None, Jt, cov_t, None,
                                                 R, h)))
        fixed.append(np.diag(propagated_covariance(A, np.ones(len(A)), None, Jt, cov_t, sw,
                                                   R, h)))
    assert np.max(np.mean(raw, axis=0) / clean) > 2.0          # the noise alone doubles some
    np.testing.assert_allclose(np.mean(fixed, axis=0), clean, rtol=0.25)
    assert np.all(np.mean(fixed, axis=0) < np.mean(raw, axis=0))


def test_the_sensitivity_is_the_central_difference_at_the_units_parameters():
    """J_θ column j = ∂μ/∂θ_j with p = p̂ + θ p⁰, each side at the same realisations."""
    params = default_parameters()
    cu = CalibrationUncertainty(names=("ke0", "cu"), nominal=(0.25, 8.0),
                                covariance=np.eye(2) * 1e-4, calibrated=2)
    seen = []

    def model_at(p):
        def model(K, reals):
            seen.append(tuple(reals))
            return np.outer(np.ones(len(K)), [p.ke0 ** 2, 3.0 * p.cu, 1.0]) + reals[:, None]
        return model

    share = CalibrationShare(cu, params, model_at, runs=4, step=0.01)
    J = share.sensitivity(np.zeros(7), np.arange(10, 14), lambda v: 2.0 * v)
    # d(2 ke0²)/dθ = 4 ke0 p⁰ (central difference: exact for a quadratic), d(6 cu)/dθ = 6 p⁰
    np.testing.assert_allclose(J[:, 0], [4 * params.ke0 * 0.25, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(J[:, 1], [0.0, 6.0 * 8.0, 0.0], atol=1e-9)
    assert set(seen) == {(10, 11, 12, 13)} and share.hf_runs == 2 * 2 * 4


def _unit_copy(tmp_path):
    import shutil

    from mfdi_core.fdi.unit import unit_files

    src = unit_files("config/units/bench_unit.yaml")
    dst = unit_files(tmp_path / "unit.yaml")
    shutil.copy("config/units/bench_unit.yaml", tmp_path / "unit.yaml")
    shutil.copy(src["map"], dst["map"])
    return json.loads(src["calibration"].read_text(encoding="utf-8")), dst["calibration"]


def test_a_malformed_calibration_entry_is_named_with_its_side_car(tmp_path, capsys):
    """A side-car whose calibrated parameters lack their sd: the unit is refused with the
    side-car's path (diagnose exits 2 with one line); the intact one loads its uncertainty."""
    from mfdi_core.cli import main
    from mfdi_core.fdi.unit import load_unit

    side, path = _unit_copy(tmp_path)
    good = json.loads(json.dumps(side))
    del side["calibrated"]["ke0"]["relative_sd"]
    path.write_text(json.dumps(side), encoding="utf-8")
    with pytest.raises(ValueError, match="calibrated: missing or malformed entry") as exc:
        load_unit(tmp_path / "unit.yaml")
    assert str(path) in str(exc.value)
    rc = main(["diagnose", "--bag", "bags/nominal", "--params", str(tmp_path / "unit.yaml"),
               "--local", "none", "--budget", "3", "--costs", "0.01,0.1"])
    err = capsys.readouterr().err
    assert rc == 2 and "relative_sd" in err and len(err.strip().splitlines()) == 1, err
    path.write_text(json.dumps(good), encoding="utf-8")
    cu = load_unit(tmp_path / "unit.yaml").calibration_uncertainty
    assert cu.names[:cu.calibrated] == tuple(n for n in good["selection"]["kept"]) + tuple(
        n for n, why in good["selection"]["dropped"].items() if "added back" in why)


def test_the_cli_applies_the_calibrations_uncertainty_unless_told(tmp_path, capsys):
    """mfdi diagnose --params: the same estimate with and without
    --no-calibration-uncertainty, larger sd with it, and the JSON says which."""
    from mfdi_core.cli import main

    args = ["diagnose", "--bag", "bags/bench_unit", "--ids", "1", "--params",
            "config/units/bench_unit.yaml", "--json", "--budget", "6", "--costs", "0.07,0.6",
            "--local-budget", "400"]
    out = {}
    for flag in ((), ("--no-calibration-uncertainty",)):
        assert main([*args, *flag]) == 0
        out[flag] = json.loads(capsys.readouterr().out)
    with_, without = out[()], out[("--no-calibration-uncertainty",)]
    assert without["unit"]["calibration_uncertainty"] is None
    listed = with_["unit"]["calibration_uncertainty"]
    assert "ke0" in listed["calibrated"] and "r0" in listed["calibrated"] | listed[
        "left_at_design"]
    a, b = with_["results"][0], without["results"][0]
    assert a["k"] == b["k"]
    assert np.all(np.asarray(a["k_std"]) >= np.asarray(b["k_std"]) - 1e-12)
    assert np.sum(a["k_std"]) > np.sum(b["k_std"])
