"""Adequacy per channel: which signal (I, each phase) the model does not explain.

mfdi_core.fdi.fit_covariance.measured_adequacy keeps each value's term of χ²,
channel_adequacy sums them per channel, and the Diagnoser's result (and its JSON) carries them.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from mfdi_core.compression import load_map
from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema import simulate
from mfdi_core.ema.params import default_parameters
from mfdi_core.fdi import Diagnoser, in_process_local_stage
from mfdi_core.fdi.diagnoser import value_channel_names
from mfdi_core.fdi.fit_covariance import channel_adequacy, measured_adequacy
from mfdi_core.fdi.identifiability import NoiseModel, observe
from mfdi_core.fdi.noise_profile import NoiseProfile

NOM = default_parameters()


def test_channel_terms_add_up_to_the_fit_and_split_its_dof():
    rng = np.random.default_rng(3)
    names = ["current"] * 100 + ["phase_a"] * 100 + ["phase_b"] * 100
    terms = rng.chisquare(1, 300)
    terms[100:200] *= 9.0                        # phase A three times its noise
    per = channel_adequacy(terms, names)
    assert list(per) == ["current", "phase_a", "phase_b"]
    assert sum(v["chi2"] for v in per.values()) == pytest.approx(terms.sum())
    assert sum(v["dof"] for v in per.values()) == pytest.approx(300 - 7)
    assert per["phase_a"]["chi2_ratio"] > 6 and per["phase_a"]["p_value"] < 1e-10
    assert 0.6 < per["current"]["chi2_ratio"] < 1.5 and per["current"]["p_value"] > 1e-3
    c = per["current"]
    assert c["p_value"] == pytest.approx(stats.chi2.sf(c["chi2"], c["dof"]))
    with pytest.raises(ValueError, match="300 χ² terms for 299 channel names"):
        channel_adequacy(terms, names[:-1])


@pytest.mark.parametrize("profiled", [False, True])
def test_the_terms_are_the_measured_chi2(profiled):
    """With and without a noise profile, the per-value terms sum to the χ² of the test."""
    rng = np.random.default_rng(5)
    n_t, c = 60, 3
    runs = rng.normal(size=(8, c * n_t)) * 0.07
    y = rng.normal(size=c * n_t) * 0.08
    chans = ["current"] * n_t + ["phase"] * (2 * n_t)
    profile = NoiseProfile.measure(runs, c, window=10) if profiled else None
    a = measured_adequacy(y, runs, chans, NoiseModel(sensor_sd=0.02), profile)
    assert a["value_chi2"].shape == (c * n_t,) and np.all(a["value_chi2"] >= 0)
    assert a["value_chi2"].sum() == pytest.approx(a["chi2"])


def test_a_phase_sensor_error_is_named_by_its_channel():
    """A unit whose phase-A sensor reads 3 % high, fitted on I + phases A, B by the local stage:
    phase A is far above its noise, I at it."""
    full = FullSignal.of("default")
    r = simulate(np.zeros(7), params=NOM, realisation=990, noise_std=0.02, seed=997)
    y = observe(r, full)
    y[full.rows("phase_a")] *= 1.03
    stage = in_process_local_stage(full, params=NOM, sensor_sd=0.02, max_evals=130,
                                   jacobian_runs=2, final_jacobian_runs=3, workers=2)
    fit, _, _ = stage.run(y, [np.zeros(7)], seed=1)
    per = channel_adequacy(fit.adequacy["value_chi2"], value_channel_names(full))
    assert list(per) == ["current", "phase_a", "phase_b"]
    assert sum(v["chi2"] for v in per.values()) == pytest.approx(fit.adequacy["chi2"])
    assert max(per, key=lambda ch: per[ch]["chi2_ratio"]) == "phase_a", per
    assert per["phase_a"]["p_value"] < 1e-6 and per["current"]["chi2_ratio"] < 1.5, per


class _ThreeChannels:
    """An observation of three channels of 100 samples (stands where a FullSignal stands)."""

    channels = ("current", "phase_a", "phase_b")
    n_samples = 100
    n_points = 300
    value_channels = ["current"] * 100 + ["phase"] * 200


class _Linear:
    """μ(k) = a + J k, each run plus white noise of 0.05 (a RealisationModel)."""

    def __init__(self) -> None:
        rng = np.random.default_rng(1)
        self.a, self.J = rng.normal(size=300), rng.normal(size=(300, 7)) * 2.0

    def mean(self, K: np.ndarray) -> np.ndarray:
        return self.a + np.atleast_2d(K) @ self.J.T

    def __call__(self, K: np.ndarray, realisations: np.ndarray) -> np.ndarray:
        eps = np.array([np.random.default_rng((7, int(q))).normal(size=300)
                        for q in realisations])
        return self.mean(K) + 0.05 * eps


def test_the_diagnosis_result_and_its_json_carry_each_channel():
    from mfdi_core.fdi.local_stage import LocalStage

    m, obs = _Linear(), _ThreeChannels()
    k_true = np.array([0.3, 0.2, 0.4, 0.1, 0.2, 0.3, 0.5])
    y = m.mean(k_true)[0] + 0.05 * np.random.default_rng(4).normal(size=300)
    y[100:200] += 0.2 * np.random.default_rng(5).normal(size=100)  # phase A not explained
    stage = LocalStage(model=m, observation=obs, noise=NoiseModel(switching_sd=0.05,
                                                                  sensor_sd=0.0),
                       jacobian_runs=2, final_jacobian_runs=6, screen_points=0,
                       final_runs=40, max_evals=400)
    out = Diagnoser(obs, [lambda K: m.mean(K)], method="ego", budget=10, seed=0,
                    local_stage=stage, costs=[1.0]).diagnose(y)
    per = out.adequacy["channels"]
    assert list(per) == ["current", "phase_a", "phase_b"]
    assert per["phase_a"]["chi2_ratio"] > 5 and per["phase_a"]["p_value"] < 1e-6, per
    assert per["current"]["p_value"] > 1e-4 and per["phase_b"]["p_value"] > 1e-4, per
    doc = json.loads(json.dumps(out.to_dict()))
    assert doc["adequacy"]["channels"]["phase_a"]["values"] == 100
    assert "value_chi2" not in doc["adequacy"]


def test_the_channel_of_every_value():
    full = FullSignal.of("default", ("current", "phase_b"))
    names = value_channel_names(full)
    assert names[:1] * 1200 == names[:1200] == ["current"] * 1200
    assert names[1200:] == ["phase_b"] * 1200
    emap = load_map("mfdi_core/data/encoding_map_default.json")
    assert value_channel_names(emap) == ["current"] * emap.n_points
