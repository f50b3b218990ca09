"""Two-stage compression: DMD vs PyDMD, energy rank, batch SOM vs MiniSom, selectors, the map."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from mfdi_core.compression import EncodingMap, FaultDatabase, fault_sensitivity
from mfdi_core.compression.baselines import gappy_reconstruct, qdeim_indices, uniform_indices
from mfdi_core.compression.dmd import (
    cumulative_energy,
    dmd,
    energy_rank,
    modal_basis,
    real_features,
)
from mfdi_core.compression.encoder import _zscore
from mfdi_core.compression.som import batch_som, grid_shape, quantization_error, select_per_neuron
from mfdi_core.sampling import scaled_lhs

RATE = 2000.0
N_E = 1200


def synthetic_signals(K: np.ndarray, noise: float = 0.05, seed: int = 0) -> np.ndarray:
    """Current-like signals whose fault sensitivity is localised in known windows.

    Slew pulse around 60 ms (short-circuit gain, eccentricity ripple), sine tracking after
    250 ms (friction offset) and a backlash spike at the first reversal (375 ms); elsewhere
    only incoherent noise.
    """
    t = (np.arange(N_E) + 0.5) / RATE
    rng = np.random.default_rng(seed)
    slew = np.exp(-((t - 0.06) / 0.03) ** 2)
    sine = np.where(t > 0.25, np.cos(2 * np.pi * 2 * (t - 0.25)), 0.0)
    out = []
    for k in K:
        y = 10 * slew + 3 * sine
        y = y + k[0] * 1.5 * np.sign(sine) * (t > 0.25)
        y = y + k[1] * 2.0 * np.exp(-((t - 0.375) / 0.004) ** 2)
        y = y + (k[2] + 0.8 * k[3] + 0.6 * k[4]) * 2.0 * slew
        y = y + k[5] * 0.8 * np.sin(2 * np.pi * 60 * t + 2 * np.pi * k[6]) * (slew > 0.1)
        out.append(y + noise * rng.standard_normal(N_E))
    return np.array(out)


def make_db(n_s: int = 40, seed: int = 0, manoeuvre: str = "synthetic@1") -> FaultDatabase:
    K = scaled_lhs(n_s, seed=seed)
    x = (np.arange(N_E) + 0.5) / RATE
    return FaultDatabase(K=K, Y=synthetic_signals(K, seed=seed).T, x=x, manoeuvre=manoeuvre,
                         sample_rate_hz=RATE, parameter_hash="synthetic",
                         model_version="synthetic", seed=seed)


@pytest.fixture(scope="module")
def db() -> FaultDatabase:
    return make_db(40)


@pytest.fixture(scope="module")
def fitted(db):
    return {sel: EncodingMap(sel, 24, energy=0.99).fit(db) for sel in ("dmd-som", "qdeim",
                                                                        "uniform")}


# -- stage 1: DMD ------------------------------------------------------------------------------
@pytest.mark.parametrize("exact", [False, True])
def test_dmd_matches_pydmd(db, exact):
    import pydmd  # test-only dependency, pinned in requirements.txt
    Y = db.Y - db.Y.mean(axis=1, keepdims=True)
    r = 8
    ours = dmd(Y, r, exact=exact)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = pydmd.DMD(svd_rank=r, exact=exact).fit(Y)
    assert len(ref.eigs) == r
    used: set[int] = set()
    for j, lam in enumerate(ours.eigenvalues):
        i = min((i for i in range(r) if i not in used), key=lambda i: abs(ref.eigs[i] - lam))
        used.add(i)
        assert abs(ref.eigs[i] - lam) < 1e-10
        a = ref.modes[:, i] / np.linalg.norm(ref.modes[:, i])
        b = ours.modes[:, j]
        c = np.vdot(a, b)
        assert np.linalg.norm(b - a * c / abs(c)) < 1e-8  # same mode up to a unit phase
    # the reduced operator is the paper's A = (B* X1)(B* X0)^+ (eqs. 3-4)
    U, s, Vt = np.linalg.svd(Y[:, :-1], full_matrices=False)
    B = U[:, :r]
    A = (B.T @ Y[:, 1:]) @ np.linalg.pinv(B.T @ Y[:, :-1])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A)),
                               np.sort_complex(ours.eigenvalues), atol=1e-10)


def test_energy_threshold_picks_documented_rank():
    s = np.sqrt([50.0, 30.0, 15.0, 4.0, 1.0])      # E_r = .50 .80 .95 .99 1.00
    np.testing.assert_allclose(cumulative_energy(s), [0.5, 0.8, 0.95, 0.99, 1.0])
    assert energy_rank(s, 0.5) == 1
    assert energy_rank(s, 0.9) == 3
    assert energy_rank(s, 0.95) == 3                # threshold met exactly: r = 3
    assert energy_rank(s, 0.96) == 4
    assert energy_rank(s, 0.999) == 5
    assert energy_rank(s, 0.999, max_rank=4) == 4   # n_s - 1 cap of a DMD
    with pytest.raises(ValueError, match="energy threshold"):
        energy_rank(s, 1.5)
    # the same rule inside the first stage, on a matrix with those singular values
    rng = np.random.default_rng(1)
    Q1 = np.linalg.qr(rng.standard_normal((200, 5)))[0]
    Q2 = np.linalg.qr(rng.standard_normal((8, 5)))[0]
    Y = Q1 @ np.diag(s) @ Q2.T
    for energy, want in ((0.9, 3), (0.96, 4), (0.5, 1)):
        mb = modal_basis(Y, energy=energy, center="none")
        assert mb.n_w == want and mb.features.shape == (200, want)


def test_real_features_pairs_and_order(db):
    res = dmd(db.Y - db.Y.mean(axis=1, keepdims=True), 9)
    V = real_features(res)
    assert V.shape == (N_E, 9)
    n_pairs = int((res.eigenvalues.imag > 0).sum())
    assert n_pairs >= 1 and (res.eigenvalues.imag < 0).sum() == n_pairs
    # a conjugate pair spans the same real plane as [Re phi, Im phi]
    j = int(np.flatnonzero(res.eigenvalues.imag > 0)[0])
    P = np.column_stack([res.modes[:, j].real, res.modes[:, j].imag])
    assert np.linalg.matrix_rank(np.column_stack([P, V]), tol=1e-8) == 9
    # deterministic: recomputation gives identical bits
    np.testing.assert_array_equal(V, real_features(dmd(db.Y - db.Y.mean(1, keepdims=True), 9)))


# -- stage 2: SOM ------------------------------------------------------------------------------
def test_batch_som_quantisation_error_vs_minisom(db):
    import minisom  # test-only dependency, pinned in requirements.txt
    mb = modal_basis(db.Y, energy=0.99)
    T = np.column_stack([_zscore(db.x[:, None]), _zscore(mb.features)])
    shape = grid_shape(24)
    assert shape == (4, 6)
    ours = batch_som(T, shape)
    ref = minisom.MiniSom(shape[0], shape[1], T.shape[1], sigma=max(shape) / 2,
                          learning_rate=0.5, random_seed=0)
    ref.pca_weights_init(T)
    ref.train_random(T, 10 * len(T))
    qe_ref = ref.quantization_error(T)
    assert quantization_error(T, ours.weights) == pytest.approx(ours.quantization_error)
    assert quantization_error(T, ref.get_weights().reshape(-1, T.shape[1])) == \
        pytest.approx(qe_ref)
    assert ours.quantization_error <= 1.1 * qe_ref   # batch SOM at least as good
    assert 0.0 <= ours.topographic_error < 0.2
    again = batch_som(T, shape)
    np.testing.assert_array_equal(ours.weights, again.weights)   # deterministic


def test_select_per_neuron_rules():
    T = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0], [5.2, 5.0], [4.9, 5.1]])
    som = batch_som(T, (1, 2), epochs=10)
    score = np.array([0.0, 3.0, 1.0, 0.5, 9.0])
    assert select_per_neuron(T, som, score, "maxvar").tolist() == [1, 4]
    proto = select_per_neuron(T, som, score, "prototype")
    assert len(proto) == 2 and proto[0] in (0, 1) and proto[1] in (2, 3, 4)
    with pytest.raises(ValueError, match="rule"):
        select_per_neuron(T, som, score, "best")


# -- baselines ---------------------------------------------------------------------------------
def test_qdeim_and_uniform_and_gappy(db):
    import scipy.linalg

    Yc = db.Y - db.Y.mean(axis=1, keepdims=True)
    U = np.linalg.svd(Yc, full_matrices=False)[0]
    idx = qdeim_indices(U, 6)
    piv = scipy.linalg.qr(U[:, :6].T, pivoting=True)[2][:6]
    assert idx.tolist() == sorted(piv.tolist())
    assert uniform_indices(11, 3).tolist() == [0, 5, 10]
    # gappy POD is exact for signals inside span(U_r) when the points are QDEIM's
    mean = db.Y.mean(axis=1)
    y = mean + U[:, :6] @ np.array([1.0, -2.0, 0.5, 0.3, 0.0, 4.0])
    np.testing.assert_allclose(gappy_reconstruct(y[idx], idx, mean, U[:, :6]), y, atol=1e-9)
    with pytest.raises(ValueError, match="fewer samples than modes"):
        qdeim_indices(U, U.shape[1] + 1)


# -- the encoding map --------------------------------------------------------------------------
def test_selectors_give_equal_counts(fitted):
    for sel, m in fitted.items():
        idx = m.sample_indices
        assert m.selector == sel
        assert len(idx) == 24 and idx.dtype == np.int64
        assert (np.diff(idx) > 0).all() and idx[0] >= 0 and idx[-1] < N_E
        assert m.n_samples == N_E and m.sample_rate_hz == RATE and m.manoeuvre == "synthetic@1"
        assert len(m.map_id) == 16
    assert len({m.map_id for m in fitted.values()}) == 3


def test_dmd_som_differs_from_uniform_and_targets_sensitive_samples(db, fitted):
    sens, _ = fault_sensitivity(db.Y, 0.99)
    ds, un = fitted["dmd-som"].sample_indices, fitted["uniform"].sample_indices
    assert len(set(ds.tolist()) & set(un.tolist())) <= 3          # not a decimation
    score_ds, score_un = sens[ds].mean(), sens[un].mean()
    # sensitivity score: mean across-fault variance at the kept samples, relative to the signal
    assert score_un == pytest.approx(sens.mean(), rel=0.35)        # uniform: average samples
    assert score_ds > 1.5 * score_un
    # most kept samples lie in the windows where the synthetic faults act
    t = db.x[ds]
    in_windows = (t < 0.12) | (t > 0.25)
    assert in_windows.mean() >= 0.8
    # and the informative windows are covered: slew, backlash spike, tracking
    assert ((t > 0.03) & (t < 0.09)).any() and (np.abs(t - 0.375) < 0.01).any()
    assert (t > 0.45).any()


def test_dmd_som_options_are_recorded_and_switchable(db):
    a = EncodingMap("dmd-som", 24, energy=0.99, rule="prototype").fit(db)
    b = EncodingMap("dmd-som", 24, energy=0.99, basis="pod", center="none").fit(db)
    assert a.definition["config"]["rule"] == "prototype"
    assert b.definition["config"]["basis"] == "pod" and b.definition["config"]["center"] == "none"
    assert a.map_id != b.map_id
    with pytest.raises(ValueError, match="selector"):
        EncodingMap("random")
    with pytest.raises(ValueError, match="som_shape"):
        EncodingMap("dmd-som", 24, som_shape=(5, 5))


def test_fit_is_deterministic(db, fitted):
    again = EncodingMap("dmd-som", 24, energy=0.99).fit(db)
    assert again.map_id == fitted["dmd-som"].map_id
    assert again.to_dict() == fitted["dmd-som"].to_dict()


def test_save_load_identical(tmp_path, db, fitted):
    y = synthetic_signals(scaled_lhs(3, seed=7), seed=7)
    for sel, m in fitted.items():
        p = m.save(tmp_path / f"{sel}.json")
        back = EncodingMap.load(p)
        assert back.map_id == m.map_id
        np.testing.assert_array_equal(back.sample_indices, m.sample_indices)
        np.testing.assert_array_equal(back.transform(y), m.transform(y))
        np.testing.assert_array_equal(back.reconstruct(back.transform(y[0])),
                                      m.reconstruct(m.transform(y[0])))
        assert back.n_w == m.n_w and back.selector == sel
        assert back.save(tmp_path / f"{sel}-again.json").read_bytes() == p.read_bytes()
        meta = json.loads(p.read_text())
        assert meta["format"] == "mfdi-encoding-map" and meta["map_id"] == m.map_id
        assert meta["definition"]["manoeuvre"] == "synthetic@1"


def test_transform_refuses_wrong_signals(fitted):
    m = fitted["dmd-som"]
    y = synthetic_signals(scaled_lhs(1, seed=3))[0]
    np.testing.assert_array_equal(m.transform(y), y[m.sample_indices])
    assert m.transform(np.stack([y, y])).shape == (2, 24)
    np.testing.assert_array_equal(
        m.transform(y, manoeuvre="synthetic@1", sample_rate_hz=2000.0), y[m.sample_indices])
    with pytest.raises(ValueError, match=r"shape \(1199,\).*expects 1200 samples"):
        m.transform(y[:-1])
    with pytest.raises(ValueError, match=r"manoeuvre 'chirp@1'.*built for 'synthetic@1'"):
        m.transform(y, manoeuvre="chirp@1")
    with pytest.raises(ValueError, match="1000 Hz.*2000 Hz"):
        m.transform(y, sample_rate_hz=1000.0)
    bad = y.copy()
    bad[17] = np.nan
    with pytest.raises(ValueError, match=r"NaN/inf at samples \[17\]"):
        m.transform(bad)
    with pytest.raises(ValueError, match="not fitted"):
        EncodingMap().transform(y)


def test_corrupt_map_file_is_refused(tmp_path, fitted):
    m = fitted["qdeim"]
    good = m.save(tmp_path / "m.json")
    text = good.read_text()
    cases = {
        "truncated.json": text[: len(text) // 2],
        "binary.json": "\x00\x01garbage",
        "foreign.json": json.dumps({"hello": 1}),
    }
    doc = json.loads(text)
    doc["definition"]["sample_indices"][0] += 1            # edited without re-hashing
    cases["edited.json"] = json.dumps(doc)
    doc = json.loads(text)
    doc["arrays"]["x_hat"]["b64"] = "!!!"
    cases["badarray.json"] = json.dumps(doc)
    for name, content in cases.items():
        p = tmp_path / name
        p.write_text(content)
        with pytest.raises(ValueError, match=r"corrupt|not an mfdi encoding map"):
            EncodingMap.load(p)
    (tmp_path / "raw.json").write_bytes(b"\xff\xfe\xfa")
    with pytest.raises(ValueError, match="corrupt"):
        EncodingMap.load(tmp_path / "raw.json")
    with pytest.raises(FileNotFoundError):
        EncodingMap.load(tmp_path / "missing.json")
