"""Diagnoser facade: API, failure handling, bad input, in-process EMA models."""
import json
import time

import numpy as np
import pytest

from mfdi_core.fdi import Diagnoser, DiagnosisResult, in_process_models
from mfdi_core.fdi.discrepancy import discrepancy, relative_error


class StubMap:
    n_points = 6
    map_id = "stub"


A = np.random.default_rng(0).normal(size=(7, 6))


def hf(K):
    K = np.atleast_2d(K)
    return K @ A + 0.05 * np.sin(3 * K[:, :1])


def lf(K):
    K = np.atleast_2d(K)
    return 0.9 * (K @ A) + 0.2


K_TRUE = np.array([0.3, 0.1, 0.5, 0.2, 0.05, 0.4, 0.6])


def test_discrepancy_and_relative_error():
    ref = np.array([1.0, 2.0, 3.0])
    assert discrepancy(ref, ref + [3.0, 4.0, 0.0]) == pytest.approx(5.0)
    d = discrepancy(ref, np.array([ref, [np.nan, 0, 0]]))
    assert d[0] == 0 and np.isnan(d[1])
    with pytest.raises(ValueError):
        discrepancy(ref, np.zeros(4))
    np.testing.assert_allclose(relative_error([0.5, 0.2], [0.25, 0.2]), [50.0, 0.0])
    assert relative_error([0.0], [0.1])[0] == np.inf


@pytest.mark.parametrize("method", ["ego", "mfei", "nm-mfei"])
def test_diagnose_returns_full_result(method):
    ref = hf(K_TRUE[None])[0]
    r = Diagnoser(StubMap(), [lf, hf], method=method, budget=12, seed=0,
                  costs=[0.25, 1.0], n_random=300, n_inner=96).diagnose(ref)
    assert isinstance(r, DiagnosisResult) and r.method == method
    assert r.k.shape == (7,) and np.all((r.k >= 0) & (r.k <= 1))
    assert r.discrepancy == pytest.approx(discrepancy(ref, hf(r.k[None])[0]), rel=1e-9)
    assert len(r.evaluations) == 2 and r.evaluations[1] > 0
    assert (r.evaluations[0] == 0) == (method == "ego")
    assert r.names[0] == "friction" and len(r.names) == 7
    h = r.history[-1]
    for key in ("k", "fidelity", "delta", "model_time_s", "loop_time_s", "ok", "error"):
        assert key in h
    assert r.stop_reason == "budget" and r.spent >= 12
    d = json.loads(json.dumps(r.to_dict()))
    assert d["method"] == method and len(d["k"]) == 7 and d["map_id"] == "stub"


@pytest.mark.parametrize("bad", ["nan", "raise", "short", "timeout"])
def test_failed_model_calls_are_recorded(bad):
    state = {"n": 0}

    def flaky(K):
        state["n"] += 1
        if state["n"] == 2:
            if bad == "nan":
                return np.full((len(K), 6), np.nan)
            if bad == "raise":
                raise RuntimeError("service unavailable")
            if bad == "short":
                return hf(K)[:, :4]
            time.sleep(0.6)
        return hf(K)

    ref = hf(K_TRUE[None])[0]
    r = Diagnoser(StubMap(), [lf, flaky], method="ego", budget=11, seed=0, n_init=[4],
                  timeout_s=0.3 if bad == "timeout" else None).diagnose(ref)
    failed = [h for h in r.history if not h["ok"]]
    assert failed and r.failed_evaluations[1] == len(failed)
    assert r.k is not None and r.stop_reason == "budget"
    msg = failed[0]["error"]
    assert {"nan": "NaN", "raise": "service unavailable", "short": "shape",
            "timeout": "timeout"}[bad] in msg


def test_bad_arguments_raise_clear_errors():
    ref = hf(K_TRUE[None])[0]
    with pytest.raises(ValueError, match="unknown method"):
        Diagnoser(StubMap(), [lf, hf], method="pso")
    with pytest.raises(ValueError, match="budget"):
        Diagnoser(StubMap(), [lf, hf], budget=0)
    with pytest.raises(ValueError, match="budget"):
        Diagnoser(StubMap(), [lf, hf], budget=-3)
    with pytest.raises(ValueError, match="informative samples"):
        Diagnoser(StubMap(), [lf, hf]).diagnose(np.zeros(5))
    with pytest.raises(ValueError, match="mismatch"):  # model signals of another map
        Diagnoser(StubMap(), [lf, lambda K: np.zeros((len(K), 9))], budget=5,
                  costs=[0.1, 1]).diagnose(ref)
    with pytest.raises(ValueError, match="models"):
        Diagnoser(StubMap(), [])
    with pytest.raises(ValueError, match="fitted EncodingMap"):
        Diagnoser(object(), [lf, hf])


def test_batch_q2_calls_models_with_one_batch_per_level():
    sizes = []

    def hf_rec(K):
        sizes.append(len(K))
        return hf(K)

    ref = hf(K_TRUE[None])[0]
    r = Diagnoser(StubMap(), [lf, hf_rec], method="ego", budget=16, seed=0, q=2).diagnose(ref)
    assert sizes[0] == 8 and set(sizes[1:]) == {2}
    assert r.discrepancy < discrepancy(ref, hf(np.full((1, 7), 0.5))[0])


def test_in_process_ema_models_and_short_diagnosis():
    from mfdi_core.compression import load_default_map

    emap = load_default_map()
    lf_m, hf_m = in_process_models(emap)
    k = np.array([0.2, 0.05, 0.3, 0.0, 0.0, 0.1, 0.5])
    y = hf_m(np.vstack([k, k]))
    assert y.shape == (2, emap.n_points) and np.allclose(y[0], y[1])
    assert lf_m(k[None]).shape == (1, emap.n_points)
    with pytest.raises(ValueError):
        in_process_models(emap, manoeuvre="no-such-manoeuvre")
    r = Diagnoser(emap, [lf_m, hf_m], method="mfei", budget=10, seed=0, n_init=[8, 4],
                  n_random=300).diagnose(y[0])
    assert r.evaluations[0] > 0 and r.evaluations[1] > 0
    assert r.costs[0] < r.costs[1]  # measured wall time: LF cheaper than HF
    assert r.map_id == emap.map_id
