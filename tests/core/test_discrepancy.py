"""The unit's model discrepancy as noise (mfdi_core.fdi.discrepancy.ModelDiscrepancy).

σ_δ,c² from the healthy baseline (its mean square less its estimation noise), added to each
value's variance by the noise model, to each channel's diagonal of the noise profile's
whitener and to the adequacy test; it does not shrink with fused manoeuvres.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema.noise_model import NoiseModel
from mfdi_core.fdi import in_process_local_stage
from mfdi_core.fdi.baseline import HealthyBaseline
from mfdi_core.fdi.discrepancy import DiscrepancyNoise, ModelDiscrepancy
from mfdi_core.fdi.fit_covariance import measured_adequacy, profile_whitener
from mfdi_core.fdi.noise_profile import NoiseProfile

N = 400


def _baseline(sd: dict[str, float], noise: dict[str, float]) -> HealthyBaseline:
    rng = np.random.default_rng(1)
    disc = {c: rng.normal(size=N) * np.sqrt(sd[c] ** 2 + noise["current" if c == "current"
                                                               else "phase"])
            for c in ("current", "phase_a", "phase_b", "phase_c")}
    return HealthyBaseline(manoeuvre="default", sample_rate_hz=2000.0, discrepancy=disc,
                           variance=noise, manoeuvres=6, model_runs=64, applied=True)


def test_the_discrepancy_is_the_healthy_excess_over_its_estimation_noise():
    sd = {"current": 0.04, "phase_a": 0.2, "phase_b": 0.15, "phase_c": 0.0}
    noise = {"current": 0.03 ** 2, "phase": 0.04 ** 2}
    d = ModelDiscrepancy.from_baseline(_baseline(sd, noise))
    for c, want in sd.items():   # a mean of N squares: 3 of its sd sqrt(2/N) of the total
        total = want ** 2 + noise["current" if c == "current" else "phase"]
        assert abs(d.variance[c] - want ** 2) <= 3 * np.sqrt(2 / N) * total, (c, d.sd())
    assert d.variance["phase_c"] >= 0.0                     # never negative
    assert d.to_dict()["sd"] == d.sd() and "6 manoeuvres" in d.to_dict()["source"]


def test_the_noise_model_adds_it_by_channel_and_keeps_it_when_fused():
    d = ModelDiscrepancy({"current": 0.04 ** 2, "phase_a": 0.2 ** 2, "phase_b": 0.1 ** 2})
    base = NoiseModel(sensor_sd=0.02)
    noise = d.noise(base, ["current", "phase_a", "phase_b"])
    kinds = ["current", "phase", "phase"]
    want = base.value_sd(kinds) ** 2 + np.array([0.04 ** 2] + [(0.2 ** 2 + 0.1 ** 2) / 2] * 2)
    np.testing.assert_allclose(noise.value_sd(kinds) ** 2, want)
    fused = dataclasses.replace(noise, reference_manoeuvres=4)
    assert isinstance(fused, DiscrepancyNoise)
    # the realisation noise shrinks with M, the discrepancy does not
    extra = fused.value_sd(kinds) ** 2 - dataclasses.replace(
        base, reference_manoeuvres=4).value_sd(kinds) ** 2
    np.testing.assert_allclose(extra, want - base.value_sd(kinds) ** 2)
    stage = in_process_local_stage(FullSignal.of("default"), sensor_sd=0.02, discrepancy=d)
    assert stage.noise.discrepancy_var == (("current", 0.04 ** 2), ("phase_a", 0.2 ** 2),
                                           ("phase_b", 0.1 ** 2))


def test_residuals_with_the_discrepancy_whiten_to_unit_variance():
    """Reference = switching + sensor noise + a white discrepancy of the stated size per
    channel: χ²/n ≈ 1 with it in the noise model (profile or not), ≫ 1 without."""
    rng = np.random.default_rng(7)
    n_t, R = 600, 8
    sw = np.array([0.07, 0.08, 0.08])
    runs = (rng.normal(size=(R, 3, n_t)) * sw[None, :, None]).reshape(R, -1)
    dsd = np.array([0.03, 0.2, 0.15])
    y = (rng.normal(size=(3, n_t)) * np.sqrt(sw ** 2 + 0.02 ** 2 + dsd ** 2)[:, None]).ravel()
    d = ModelDiscrepancy(dict(zip(("current", "phase_a", "phase_b"), dsd ** 2, strict=True)))
    plain = NoiseModel(sensor_sd=0.02)
    noise = d.noise(plain, ["current", "phase_a", "phase_b"])
    kinds = ["current"] * n_t + ["phase"] * (2 * n_t)
    profile = NoiseProfile.measure(runs, 3, window=50)
    mu = runs.mean(axis=0)
    for prof in (None, profile):
        with_d = measured_adequacy(y + mu, runs, kinds, noise, prof)
        without = measured_adequacy(y + mu, runs, kinds, plain, prof)
        assert 0.85 < with_d["chi2_ratio"] < 1.25, with_d["chi2_ratio"]
        assert without["chi2_ratio"] > 3.0
    W = profile_whitener(profile, noise, R)
    white = profile.apply(W, y)
    assert 0.85 < float(np.var(white)) < 1.25
    # without a discrepancy the whitener is the profile's own
    np.testing.assert_allclose(profile_whitener(profile, plain, R),
                               profile.whitener(R, 0.02, 1, True, 0.0))
