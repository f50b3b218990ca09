"""Identifiability tools and the local stage: noise model, CRLB, Gauss–Newton, χ².

The synthetic tests use a linear-Gaussian model whose Cramér–Rao bound is known in closed form;
the physics tests use the HF simulator with independent switching realisations.
"""
from __future__ import annotations

import numpy as np
import pytest

from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema import simulate
from mfdi_core.fdi.design import design_runs, projected_noise, regression_jacobian
from mfdi_core.fdi.gauss_newton import bounded_step, local_fit
from mfdi_core.fdi.identifiability import (
    NoiseModel,
    ObservedModel,
    Realisations,
    central_jacobian,
    crlb_sd,
    difference_spans,
    fisher_information,
    jacobian,
    jacobian_noise_var,
    observe,
)
from mfdi_core.fdi.local_stage import LocalStage, permuted_starts

K0 = np.array([0.3, 0.1, 0.2, 0.05, 0.05, 0.1, 0.5])


# ----------------------------------------------------------------------------- noise model

def test_noise_model_adds_reference_model_and_sensor_variances():
    nm = NoiseModel(switching_sd=0.066, phase_switching_sd=0.073, sensor_sd=0.02,
                    model_realisations=2)
    sd = nm.value_sd(["current", "phase"])
    assert sd[0] == pytest.approx(np.sqrt(0.066 ** 2 * 1.5 + 0.02 ** 2))
    assert sd[1] == pytest.approx(np.sqrt(0.073 ** 2 * 1.5 + 0.02 ** 2))
    # a noise-free model leaves the reference's own noise; M fused references divide it by M
    free = NoiseModel(model_realisations=0, reference_manoeuvres=4).value_sd(1)[0]
    assert free == pytest.approx(np.sqrt((0.066 ** 2 + 0.02 ** 2) / 4))
    same = NoiseModel(reference_switching=False, sensor_sd=0.0, model_realisations=1)
    assert same.value_sd(3) == pytest.approx(np.full(3, 0.066))
    # a healthy baseline from 4 manoeuvres and 16 runs adds b = 1/4 + 1/16 of both parts
    based = NoiseModel(model_realisations=0, reference_manoeuvres=2, baseline_share=0.3125)
    assert based.reference_shares() == pytest.approx((0.8125, 0.8125))
    assert based.value_sd(1)[0] == pytest.approx(np.sqrt((0.066 ** 2 + 0.02 ** 2) * 0.8125))


# ----------------------------------------------------------------------------- CRLB

def test_crlb_matches_closed_form_and_flags_unreached_directions():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(200, 7))
    sd = np.full(200, 0.5)
    F = fisher_information(J, sd)
    np.testing.assert_allclose(F, J.T @ J / 0.25)
    np.testing.assert_allclose(crlb_sd(F), np.sqrt(np.diag(np.linalg.inv(F))))
    np.testing.assert_allclose(crlb_sd(F, manoeuvres=4), crlb_sd(F) / 2)
    # the noise a measured J carries is taken out of F: the bound widens, never narrows
    v = np.full(J.shape, 0.01)
    assert np.all(crlb_sd(fisher_information(J, sd, v)) > crlb_sd(F))
    J[:, 6] = 0.0  # k7 leaves no trace in the signal
    sd7 = crlb_sd(fisher_information(J, sd))
    assert np.isinf(sd7[6]) and np.all(np.isfinite(sd7[:6]))


def test_signal_observation_keeps_channels_and_refuses_lf_phases():
    obs = FullSignal.of(channels=("current", "phase_b"))
    hf = simulate(K0, "hf")
    vals = observe(hf, obs)
    assert obs.n_points == vals.size == 2 * hf.current.size
    np.testing.assert_array_equal(vals[hf.current.size:], hf.phase_currents[:, 1])
    assert obs.value_channels == ["current"] * 1200 + ["phase"] * 1200
    with pytest.raises(ValueError, match="phase currents"):
        observe(simulate(K0, "lf"), obs)
    with pytest.raises(ValueError, match="unknown channel"):
        FullSignal.of(channels=("current", "torque"))


# ------------------------------------------------------------------ local stage, synthetic

class LinearModel:
    """μ(k) = a + J k (+ a mild quadratic term), each run plus white 'switching' noise."""

    def __init__(self, n: int = 300, noise: float = 0.05, curvature: float = 0.0,
                 seed: int = 1) -> None:
        rng = np.random.default_rng(seed)
        self.a = rng.normal(size=n)
        self.J = rng.normal(size=(n, 7)) * 2.0
        self.Q = rng.normal(size=(n, 7)) * curvature
        self.noise = noise
        self.runs = 0

    def mean(self, K: np.ndarray) -> np.ndarray:
        K = np.atleast_2d(K)
        return self.a + K @ self.J.T + (K ** 2) @ self.Q.T

    def __call__(self, K: np.ndarray, realisations: np.ndarray) -> np.ndarray:
        K = np.atleast_2d(K)
        self.runs += len(K)
        eps = np.array([np.random.default_rng((7, int(r))).normal(size=self.a.size)
                        for r in realisations])
        return self.mean(K) + self.noise * eps


def test_central_jacobian_of_a_linear_model_is_its_matrix():
    m = LinearModel(noise=0.0)
    J = central_jacobian(m, np.full(7, 0.5), 0.05, 1, Realisations(1))
    np.testing.assert_allclose(J, m.J, atol=1e-9)
    Jb = central_jacobian(m, np.zeros(7), 0.05, 1, Realisations(1))  # one-sided at k = 0
    np.testing.assert_allclose(Jb, m.J, atol=1e-9)


def test_regression_jacobian_is_exact_for_a_quadratic_model_and_reports_its_noise():
    """Fold-over design: the slope is free of the quadratic terms (a central difference's
    property); with noise, the scatter of Ĵ over designs is σ²·g, g = [(AᵀA)⁻¹]_ii."""
    m = LinearModel(noise=0.0, curvature=0.5)
    c = np.full(7, 0.5)
    runs = design_runs(m, c, 0.05, 32, Realisations(1))
    assert len(runs.K) == 32
    J, g = regression_jacobian(runs, c)
    np.testing.assert_allclose(J, m.J + 2 * c * m.Q, atol=1e-9)
    np.testing.assert_allclose(g, 1.0 / (32 * 0.05 ** 2))  # orthogonal design
    noisy = LinearModel(noise=0.2)
    Js = [regression_jacobian(design_runs(noisy, c, 0.05, 32, Realisations(100 * i + 1)), c)[0]
          for i in range(60)]
    emp = np.var(np.array(Js), axis=0, ddof=1).mean()
    assert emp == pytest.approx(0.2 ** 2 * g[0], rel=0.15)
    # pooled over two centres: regressed at the second, the intercept absorbs the shift
    lin = LinearModel(noise=0.0)
    runs = design_runs(lin, c, 0.05, 32, Realisations(1)) \
        + design_runs(lin, c + 0.01, 0.05, 32, Realisations(99))
    J2, g2 = regression_jacobian(runs, c + 0.01, radius=0.02)
    np.testing.assert_allclose(J2, lin.J, atol=1e-9)
    assert np.all(g2 < g)


class FaultLikeNoiseModel(LinearModel):
    """Each run behaves as if k were off by δk_r (sd ``jitter``), plus white noise: the shape
    the HF switching noise has along the fault signatures."""

    def __init__(self, jitter: float = 0.01, **kw) -> None:
        super().__init__(**kw)
        self.jitter = jitter

    def __call__(self, K: np.ndarray, realisations: np.ndarray) -> np.ndarray:
        K = np.atleast_2d(K)
        dk = np.array([np.random.default_rng((11, int(r))).normal(size=7) for r in realisations])
        return super().__call__(K + self.jitter * dk, realisations)


def test_projected_noise_of_fault_like_noise_is_its_bound():
    """Σ = v I + J Σ_k Jᵀ: Cov(B e) = v (JᵀJ)⁻¹ + Σ_k = (JᵀΣ⁻¹J)⁻¹ (Woodbury)."""
    rng = np.random.default_rng(2)
    n, v = 200, 0.3
    J = rng.normal(size=(n, 3))
    Sk = np.diag([0.01, 0.02, 0.005]) ** 2
    E = np.sqrt(v) * rng.normal(size=(20_000, n)) \
        + rng.multivariate_normal(np.zeros(3), Sk, size=20_000) @ J.T
    C = projected_noise(J, E)
    Sigma = v * np.eye(n) + J @ Sk @ J.T
    bound = np.linalg.inv(J.T @ np.linalg.solve(Sigma, J))
    np.testing.assert_allclose(np.diag(C), np.diag(bound), rtol=0.05)
    np.testing.assert_allclose(np.diag(bound), np.diag(v * np.linalg.inv(J.T @ J) + Sk),
                               rtol=1e-9)


def test_covariance_from_runs_covers_fault_like_noise_where_the_laplace_one_does_not():
    """References and runs carry fault-like noise: the local stage's covariance measured from
    replicate runs at its answer matches the estimator's scatter over references; the Laplace
    covariance of the per-sample noise model is several times too small."""
    m = FaultLikeNoiseModel(jitter=0.003, noise=0.05, n=2000)
    k_true = np.array([0.4, 0.2, 0.3, 0.1, 0.15, 0.25, 0.6])
    est, measured, laplace = [], [], []
    for i in range(24):
        y = m(k_true[None], np.array([10_000_000 + i]))[0]
        fits = []
        for from_runs in (True, False):
            stage = LocalStage(model=m, observation=_Obs(m.a.size),
                               noise=NoiseModel(switching_sd=0.05, sensor_sd=0.0),
                               jacobian_runs=1, final_jacobian_runs=4, screen_points=0,
                               boundary_runs=0, polish_step=0.02, covariance_from_runs=from_runs,
                               cartesian_eccentricity=False)
            fits.append(stage.run(y, [k_true], seed=i)[0])
        est.append(fits[0].k)
        measured.append(fits[0].k_std)
        laplace.append(fits[1].k_std)
    emp = np.array(est).std(axis=0, ddof=1)
    assert np.all(np.median(laplace, axis=0) < 0.5 * emp), (laplace, emp)
    np.testing.assert_allclose(np.median(measured, axis=0), emp, rtol=0.35)
    covered = np.abs(np.array(est) - k_true) <= 1.96 * np.array(measured)
    assert covered.mean() >= 0.85


def test_corrected_step_removes_the_attenuation_of_a_noisy_jacobian():
    """With J's noise in the normal matrix, the plain Gauss–Newton step falls short in the weak
    directions; the corrected one does not (mean over many J draws)."""
    rng = np.random.default_rng(0)
    n, d = 400, 3
    J0 = rng.normal(size=(n, d)) * np.array([1.0, 0.3, 0.1])
    truth = np.array([0.02, 0.05, 0.1])
    r = J0 @ truth
    v = np.full((n, d), 0.05 ** 2)
    sd = np.ones(n)
    c = np.full(d, 0.5)
    plain, fixed = [], []
    for _ in range(200):
        J = J0 + 0.05 * rng.normal(size=(n, d))
        plain.append(bounded_step(J, r, sd, c, 1.0))
        fixed.append(bounded_step(J, r, sd, c, 1.0, v))
    plain, fixed = np.mean(plain, axis=0), np.mean(fixed, axis=0)
    assert plain[2] < 0.9 * truth[2]
    np.testing.assert_allclose(fixed, truth, rtol=0.1)


def test_local_fit_reaches_the_bound_with_honest_intervals():
    """Many references: the estimator's scatter is its reported sd, the intervals cover."""
    m = LinearModel(curvature=0.3)
    k_true = np.array([0.4, 0.2, 0.3, 0.1, 0.15, 0.25, 0.6])
    ref_noise = 0.05
    R = 2
    sd = np.full(m.a.size, np.sqrt(ref_noise ** 2 + m.noise ** 2 / R))
    rng = np.random.default_rng(3)
    est, std, chi = [], [], []
    for i in range(30):
        y = m.mean(k_true)[0] + ref_noise * rng.normal(size=m.a.size)
        start = np.clip(k_true + rng.uniform(-0.2, 0.2, 7), 0, 1)
        fit = local_fit(m, y, sd, start, reals=Realisations(1000 * (i + 1)), model_runs=R,
                        jacobian_runs=1, final_jacobian_runs=2)
        est.append(fit.k)
        std.append(fit.k_std)
        chi.append(fit.chi2_ratio)
    est, std = np.array(est), np.array(std)
    bound = crlb_sd(fisher_information(m.J + 2 * k_true * m.Q, sd))
    emp = est.std(axis=0, ddof=1)
    assert np.all(emp < 1.5 * bound), (emp, bound)
    assert np.all(np.abs(est.mean(axis=0) - k_true) < 3 * bound / np.sqrt(30) + 0.2 * bound)
    np.testing.assert_allclose(np.median(std, axis=0), bound, rtol=0.25)
    covered = np.abs(est - k_true) <= 1.96 * std
    assert covered.mean() >= 0.85
    assert np.median(chi) == pytest.approx(1.0, abs=0.15)


def test_local_fit_reports_a_wrong_model_through_chi2():
    m = LinearModel()
    sd = np.full(m.a.size, np.sqrt(0.05 ** 2 + m.noise ** 2 / 2))
    y = m.mean(np.full(7, 0.3))[0] + 0.5 * np.sin(np.arange(m.a.size))  # unmodelled term
    fit = local_fit(m, y, sd, np.full(7, 0.3), reals=Realisations(5), jacobian_runs=1)
    assert fit.chi2_ratio > 5 and fit.p_value < 1e-6


def test_permuted_starts_cover_the_short_circuit_orderings():
    starts = permuted_starts(np.array([0.1, 0.2, 0.3, 0.0, 0.0, 0.4, 0.5]))
    assert len(starts) == 3  # two equal components: 3 distinct orderings
    triples = {tuple(s[2:5]) for s in starts}
    assert triples == {(0.3, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, 0.0, 0.3)}
    assert all(np.array_equal(s[[0, 1, 5, 6]], [0.1, 0.2, 0.4, 0.5]) for s in starts)


def test_local_stage_restarts_from_the_right_phase():
    """A model symmetric in the SC triple up to a small phase signature: the stage starts
    from the wrong phase's basin, screens the permutations, and ends in the right one."""

    class PhaseModel(LinearModel):
        def mean(self, K):
            K = np.atleast_2d(K)
            sc = K[:, 2:5]
            sym = np.sort(sc, axis=1)  # what I alone would see: the triple up to order
            return (self.a + np.hstack([K[:, :2], sym, K[:, 5:]]) @ self.J.T
                    + 0.3 * sc @ self.Q[:, :3].T)

    m = PhaseModel(noise=0.02, curvature=1.0)
    k_true = np.array([0.2, 0.1, 0.4, 0.0, 0.05, 0.1, 0.5])
    sd = np.full(m.a.size, np.sqrt(0.02 ** 2 + 0.02 ** 2 / 2))
    y = m.mean(k_true)[0] + 0.02 * np.random.default_rng(0).normal(size=m.a.size)
    wrong = k_true.copy()
    wrong[2:5] = [0.0, 0.4, 0.05]
    stage = LocalStage(model=m, observation=type("Obs", (), {"n_points": m.a.size})(),
                       noise=NoiseModel(), jacobian_runs=1, final_jacobian_runs=1,
                       screen_points=0)
    stage.sd = lambda: sd  # type: ignore[method-assign]
    stage.switching_var = lambda: None  # type: ignore[method-assign]
    best, fits, spent = stage.run(y, [wrong])
    assert np.abs(best.k - k_true).max() < 0.02
    assert best.chi2_ratio < 1.3 and spent == m.runs


# ----------------------------------------------------------------------------- physics (HF)

def test_friction_estimate_scatter_is_its_cramer_rao_bound():
    """≥ 20 independent noisy references of one fault (HF, another switching realisation each,
    0.02 A sensor noise): the local stage's estimator, linearised at the fault with a J
    measured once, has an empirical friction sd within 1.5× the CRLB and no bias beyond 2 sd.
    """
    obs = FullSignal.of()
    model = ObservedModel(obs, workers=2)
    R = 2
    sd = NoiseModel(model_realisations=R).value_sd(obs.value_channels)
    J = jacobian(K0, step=0.05, realisations=12, encoding_map=obs, workers=2)
    jv = jacobian_noise_var(obs.value_channels, 12, difference_spans(K0, 0.05))
    bound = crlb_sd(fisher_information(J, sd, jv))
    est = []
    for i in range(20):
        ref = observe(simulate(K0, realisation=900_000_000 + i, noise_std=0.02, seed=i), obs)
        fit = local_fit(model, ref, sd, K0, reals=Realisations(10_000 * (i + 1)),
                        model_runs=R, max_iter=0, jacobian=J, jacobian_noise_var=jv)
        est.append(fit.k[0])
    est = np.array(est)
    emp = est.std(ddof=1)
    print(f"friction: empirical sd {emp:.5f}, CRLB {bound[0]:.5f}, mean error "
          f"{est.mean() - K0[0]:+.5f}")
    assert emp < 1.5 * bound[0], (emp, bound[0])
    assert abs(est.mean() - K0[0]) < 2 * bound[0], (est.mean(), bound[0])


# ----------------------------------------------------------------------------- Diagnoser

class _Obs:
    """A stand-in observation of n values (channels all 'current')."""

    def __init__(self, n: int) -> None:
        self.n_points = n


def test_diagnoser_local_stage_fuses_manoeuvres_and_reports_intervals():
    """M references of one health state: one diagnosis whose sd follows the noise of their
    mean (σ² = σ_ref²/M + σ_model²/R), the 95 % interval and adequacy in the result."""
    import json

    from mfdi_core.fdi import Diagnoser

    ref_sd = 0.05
    m = LinearModel(n=200, noise=ref_sd)
    k_true = np.array([0.3, 0.2, 0.4, 0.1, 0.2, 0.3, 0.5])

    def hf(K):  # the global stage's view: the deterministic model
        return m.mean(K)

    stage = LocalStage(model=m, observation=_Obs(200),
                       noise=NoiseModel(switching_sd=ref_sd, sensor_sd=0.0),
                       jacobian_runs=2, final_jacobian_runs=12, screen_points=0,
                       final_runs=400, max_evals=1600)  # sd measured from 400 replicates: ±4 %
    rng = np.random.default_rng(4)
    refs = m.mean(k_true)[0] + ref_sd * rng.normal(size=(4, 200))
    one = Diagnoser(_Obs(200), [hf], method="ego", budget=10, seed=0, local_stage=stage,
                    costs=[1.0]).diagnose(refs[0])
    four = Diagnoser(_Obs(200), [hf], method="ego", budget=10, seed=0, local_stage=stage,
                     costs=[1.0]).diagnose(refs)
    assert four.manoeuvres == 4 and one.manoeuvres == 1
    # σ² = σ_ref²/M + σ_ref²/R with R = 2 model runs per manoeuvre (2M for M fused)
    expected = np.sqrt((1 / 4 + 1 / 8) / (1 + 1 / 2))
    np.testing.assert_allclose(four.k_std / one.k_std, expected, rtol=0.2)
    for r in (one, four):
        assert np.all(np.abs(r.k - k_true) <= 4 * r.k_std)
        assert np.all(r.k_low <= r.k) and np.all(r.k <= r.k_high)
        assert r.adequacy["chi2_ratio"] < 1.3 and r.local_evaluations > 0
    d = json.loads(json.dumps(four.to_dict()))
    assert len(d["k_std"]) == 7 and d["adequacy"]["dof"] == 193
    with pytest.raises(ValueError, match="informative samples"):
        Diagnoser(_Obs(200), [hf], method="ego", budget=4, local_stage=stage).diagnose(
            np.zeros((2, 199)))
    # a bad local reference is refused before the global stage runs
    calls = []

    def counted(K):
        calls.append(len(K))
        return hf(K)

    with pytest.raises(ValueError, match="local reference"):
        Diagnoser(_Obs(200), [counted], method="ego", budget=4, local_stage=stage).diagnose(
            refs[0], np.zeros(150))
    with pytest.raises(ValueError, match="4 references but 1 local"):
        Diagnoser(_Obs(200), [counted], method="ego", budget=4, local_stage=stage).diagnose(
            refs, refs[0])
    assert calls == []


def test_boundary_check_keeps_absent_faults_possible():
    """A fault whose effect vanishes at 0 (here quadratic, tiny) gets lower bound 0 even when
    its Laplace interval sits above 0; a clearly present fault keeps its interval."""
    from mfdi_core.fdi.local_stage import LocalFit, _Residual

    class Quadratic(LinearModel):
        def mean(self, K):
            K = np.atleast_2d(K)
            lin = K.copy()
            lin[:, 5] = 0.0
            return self.a + lin @ self.J.T + 0.05 * (K[:, 5:6] ** 2) * self.Q[:, 5]

    m = Quadratic(noise=0.02, curvature=1.0)
    k_true = np.array([0.3, 0.1, 0.2, 0.0, 0.0, 0.0, 0.5])
    sd = np.full(m.a.size, np.sqrt(0.02 ** 2 * 1.5))
    y = m.mean(k_true)[0] + 0.02 * np.random.default_rng(1).normal(size=m.a.size)
    k_hat = k_true.copy()
    k_hat[5] = 0.1
    fit = LocalFit(k=k_hat, cov=np.eye(7) * 1e-6, k_std=np.full(7, 1e-3), chi2=300.0,
                   dof=293, p_value=0.4, evaluations=0, iterations=0, stop_reason="test",
                   start=k_hat)
    stage = LocalStage(model=m, observation=_Obs(m.a.size), noise=NoiseModel(switching_sd=0.02))
    fine = _Residual(m, y, sd, stage.switching_var(), None)
    spent = stage._boundary_check(fine, fit, Realisations(77))
    assert 5 in fit.zero_compatible
    assert not {0, 1, 2, 6} & set(fit.zero_compatible)
    # k̂ and the four amplitudes with k_low > 0 (k7 = 0 is a phase, not an absent fault)
    assert spent == 5 * stage.boundary_runs


def test_local_stage_too_small_a_budget_keeps_the_global_result():
    from mfdi_core.fdi import Diagnoser

    m = LinearModel(n=50, noise=0.01)
    stage = LocalStage(model=m, observation=_Obs(50), noise=NoiseModel(switching_sd=0.01),
                       max_evals=20)
    r = Diagnoser(_Obs(50), [lambda K: m.mean(K)], method="ego", budget=6, seed=0,
                  local_stage=stage, costs=[1.0]).diagnose(m.mean(np.full(7, 0.2))[0])
    assert r.k is not None and r.k_std is None and r.local_stop.startswith("not run")
    assert "max_evals" in r.local_stop


# ----------------------------------------------------------------------------- CLI

def test_identifiability_cli_reports_both_bounds_and_refuses_bad_input(capsys):
    """`mfdi identifiability --full --measured --json`: the per-sample CRLB and the bound under
    the measured noise, both positive; on I alone the two agree within a small factor (the
    fault-like part of the switching noise lives mostly in the phase currents' directions)."""
    import json

    from mfdi_core.cli import main as cli_main

    assert cli_main(["identifiability", "--k", ",".join(map(str, K0)), "--full", "--json",
                     "--measured", "--realisations", "2", "--workers", "2"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["names"][0] == "friction" and len(d["crlb_sd"]) == len(d["measured_sd"]) == 7
    crlb, measured = np.array(d["crlb_sd"], float), np.array(d["measured_sd"], float)
    assert np.all(crlb > 0) and np.all(measured > 0)
    assert 0.3 < measured[0] / crlb[0] < 5.0, (measured, crlb)
    assert cli_main(["identifiability", "--k", ",".join(map(str, K0)), "--manoeuvres", "0"]) != 0
    assert "--manoeuvres must be >= 1" in capsys.readouterr().err
