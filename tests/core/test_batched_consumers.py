"""The consumers of many HF runs batch them, and a batch gives the runs one at a time would.

``simulate_rows`` cuts rows into lock-step groups of ``LANES`` spread over the workers; the
observed model (local stage, campaigns), the parameter model (unit calibration) and the global
stage's in-process model run through it. Each lane equals the scalar run within rounding, so
every consumer must give what its rows simulated one by one give: checked against loops of
:func:`mfdi_core.ema.simulate` on fixed cases, including a whole (small) local stage.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema import default_parameters, simulate
from mfdi_core.ema.observed import ObservedModel, observe
from mfdi_core.ema.run_blocks import LANES, run_blocks, simulate_rows

#: each lane against the scalar run [A] (they agree to rounding; the brief allows 1e-9 A)
TOL_A = 1e-9


def _scalar(K, reals, params=None):
    params = [params] * len(K) if params is None or not isinstance(params, list) else params
    return [simulate(np.clip(k, 0.0, 1.0), "hf", "default", params=p, realisation=int(r),
                     diagnostics=False) for k, r, p in zip(K, reals, params, strict=True)]


def test_run_blocks_fill_lanes_and_every_worker():
    assert run_blocks([16], 2) == [(0, 8), (8, 16)]
    assert run_blocks([12], 2) == [(0, 8), (8, 12)]              # a short last group
    assert run_blocks([20], 1) == [(0, 8), (8, 16), (16, 20)]
    assert run_blocks([2], 2) == [(0, 1), (1, 2)]                # two scalar runs: two workers
    assert run_blocks([2], 1) == [(0, 2)]
    assert run_blocks([5], 2) == [(0, 5)]                        # one lock-step call: not cut
    assert run_blocks([4, 2], 2) == [(0, 4), (4, 6)]             # parameter sets never mixed
    assert run_blocks([3, 9], 3) == [(0, 3), (3, 11), (11, 12)]
    assert run_blocks([], 2) == []
    with pytest.raises(ValueError, match="workers"):
        run_blocks([4], 0)
    with pytest.raises(ValueError, match="group size"):
        run_blocks([-1], 2)


def test_simulate_rows_equals_runs_one_by_one_whatever_the_workers():
    rng = np.random.default_rng(3)
    K = rng.uniform(0.0, 0.3, (LANES + 3, 7))
    reals = np.arange(LANES + 3) + 11
    other = replace(default_parameters(), r0=default_parameters().r0 * 1.05)
    params = [None] * 5 + [other] * (LANES - 2)      # two parameter sets, each its own groups
    one = simulate_rows(K, reals, params=params, workers=1)
    two = simulate_rows(K, reals, params=params, workers=2)
    ref = _scalar(K, reals, params)
    for a, b, s in zip(one, two, ref, strict=True):
        np.testing.assert_array_equal(a.current, b.current)     # the cut changes nothing
        assert np.max(np.abs(a.current - s.current)) <= TOL_A
        assert np.max(np.abs(a.phase_currents - s.phase_currents)) <= TOL_A
        assert a.realisation == s.realisation and a.params_hash == s.params_hash
    # the other parameter set does act (the test would not see a mix-up otherwise)
    assert np.max(np.abs(ref[5].current - simulate(K[5], realisation=int(reals[5]),
                                                   diagnostics=False).current)) > 1e-3
    with pytest.raises(ValueError, match="one per row"):
        simulate_rows(K, reals, params=params[:3], workers=1)


def test_observed_model_and_parameter_model_equal_their_scalar_runs():
    from mfdi_core.fdi.parameter_model import ParameterModel

    obs = FullSignal.of("default", ("current", "phase_a"))
    K = np.array([[0.2, 0.1, 0.0, 0.05, 0.0, 0.0, 0.0]] * 3 + [[0.0, 0.3, 0.1, 0.0, 0.0, 0.1, 0.4]])
    reals = np.array([5, 6, 7, 8])
    got = ObservedModel(obs, "hf", workers=2)(K, reals)
    want = np.array([observe(r, obs) for r in _scalar(K, reals)])
    assert got.shape == want.shape and np.max(np.abs(got - want)) <= TOL_A

    pm = ParameterModel(FullSignal.of("default", ("current",)), ("r0", "fs0"), workers=2)
    theta = np.array([[0.1, -0.2]] * 3 + [[0.0, 0.3]] * 2)
    reals = np.arange(5) + 40
    got = pm(theta, reals)
    ps = [pm.params_at(t) for t in theta]
    want = np.array([r.current for r in _scalar(np.zeros((5, 7)), reals, ps)])
    assert np.max(np.abs(got - want)) <= TOL_A and pm.runs == 5
    with pytest.raises(ValueError, match="one per row"):
        pm(theta, reals[:2])


def test_in_process_model_batch_equals_rows_one_by_one():
    from mfdi_core.compression import load_default_map
    from mfdi_core.fdi import in_process_models

    emap = load_default_map()
    _, hf = in_process_models(emap)
    K = np.random.default_rng(5).uniform(0.0, 0.4, (4, 7))
    got = hf(K)
    want = np.array([emap.transform(simulate(k).current, manoeuvre="default") for k in K])
    assert np.max(np.abs(got - want)) <= TOL_A


class _ScalarModel:
    """The local stage's model with every row simulated on its own (no lanes, no pool)."""

    def __init__(self, observation):
        self.observation = observation

    def __call__(self, K, realisations):
        K = np.atleast_2d(np.asarray(K, float))
        return np.array([observe(r, self.observation) for r in _scalar(K, realisations)])


def test_batched_local_stage_equals_the_scalar_one():
    """A small local stage on the HF model (one start, one coarse and one fine fit): batched
    (lanes, two workers) and scalar give the same estimate, χ² and runs."""
    from mfdi_core.fdi.identifiability import NoiseModel
    from mfdi_core.fdi.local_stage import LocalStage

    obs = FullSignal.of("default", ("current",))
    k_true = np.array([0.25, 0.15, 0.0, 0.0, 0.0, 0.0, 0.0])
    y = simulate(k_true, realisation=77, noise_std=0.02, seed=3).current
    settings = dict(observation=obs, noise=NoiseModel(), model_runs=1, jacobian_runs=1,
                    final_jacobian_runs=1, max_iter=1, max_fits=1, coarse_fits=1,
                    coarse_iter=1, screen_points=0, polish_iter=0, adequacy_runs=0,
                    boundary_runs=0, profile_runs=0, covariance_from_runs=False,
                    max_evals=90)
    start = [np.array([0.15, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0])]
    batched = LocalStage(model=ObservedModel(obs, "hf", workers=2), **settings).run(y, start)
    scalar = LocalStage(model=_ScalarModel(obs), **settings).run(y, start)
    (bb, _, b_runs), (sb, _, s_runs) = batched, scalar
    assert b_runs == s_runs > 40
    np.testing.assert_allclose(bb.k, sb.k, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bb.chi2, sb.chi2, rtol=1e-9)
    # and the stage moved toward the truth (friction and backlash from the swapped start)
    assert abs(bb.k[0] - k_true[0]) < abs(start[0][0] - k_true[0])
