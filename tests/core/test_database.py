"""Fault database: validation of bad input, persistence, parallel and resumable building."""
from __future__ import annotations

import numpy as np
import pytest

import mfdi_core.compression.database as dbmod
from mfdi_core.compression import EncodingMap, FaultDatabase, build_database

N_E = 1200
X = (np.arange(N_E) + 0.5) / 2000.0


def _meta(**kw):
    return dict(manoeuvre="synthetic@1", sample_rate_hz=2000.0, parameter_hash="p",
                model_version="m", **kw)


def _signals(K: np.ndarray) -> np.ndarray:
    """(n, n_e) smooth signals depending on k (a stand-in for the HF model)."""
    t = X[None, :]
    return (np.sin(2 * np.pi * 3 * t) * (1 + K[:, :1]) + K[:, 1:2] * t
            + 0.2 * K[:, 2:3] * np.cos(2 * np.pi * 40 * t) + 0.1 * K[:, 5:6] * (t > 0.3))


def _db(n: int, seed: int = 0) -> FaultDatabase:
    K = np.random.default_rng(seed).random((n, 7))
    return FaultDatabase(K=K, Y=_signals(K).T, x=X, **_meta())


# -- bad input -----------------------------------------------------------------------------------
def test_nan_signals_are_named():
    db = _db(8)
    Y = db.Y.copy()
    Y[100, 3] = np.nan
    Y[5, 6] = np.inf
    with pytest.raises(ValueError, match=r"NaN/inf in columns 3, 6"):
        FaultDatabase(K=db.K, Y=Y, x=X, **_meta())


def test_mismatched_lengths_are_named():
    K = np.random.default_rng(0).random((4, 7))
    sig = list(_signals(K))
    sig[2] = sig[2][:-10]
    with pytest.raises(ValueError, match=r"signals \[2\] have shapes \[\(1190,\)\].*mismatched"):
        FaultDatabase.from_signals(K, sig, X, **_meta())
    with pytest.raises(ValueError, match="4 fault vectors but 3 signal columns"):
        FaultDatabase(K=K, Y=_signals(K)[:3].T, x=X, **_meta())
    with pytest.raises(ValueError, match="1200 samples but the grid x has 1199"):
        FaultDatabase(K=K, Y=_signals(K).T, x=X[:-1], **_meta())
    with pytest.raises(ValueError, match="grid spacing"):
        FaultDatabase(K=K, Y=_signals(K).T, x=X, **{**_meta(), "sample_rate_hz": 1000.0})
    # the fault contract's one check (mfdi_core.ema.faults) names the first bad component
    with pytest.raises(ValueError, match=r"fault database: K\[0, 0\] \(k1 'friction'\) = .* "
                       r"outside the allowed range \[0, 1\]"):
        FaultDatabase(K=K + 1.0, Y=_signals(K).T, x=X, **_meta())
    bad = K.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match=r"fault database: K\[2, 4\] \(k5 'short_circuit_c'\)"):
        FaultDatabase(K=bad, Y=_signals(K).T, x=X, **_meta())
    with pytest.raises(ValueError, match=r"fault database: fault batch K must have shape "
                       r"\(n >= 1, 7\), got \(4, 6\)"):
        FaultDatabase(K=K[:, :6], Y=_signals(K).T, x=X, **_meta())


def test_fewer_samples_than_modes():
    small = _db(5)
    with pytest.raises(ValueError, match="fewer samples than modes"):
        EncodingMap("dmd-som", 10, rank=6).fit(small)
    with pytest.raises(ValueError, match="fewer samples than modes"):
        EncodingMap("qdeim", 10).fit(small)
    with pytest.raises(ValueError, match="at least 3 snapshots"):
        EncodingMap().fit(_db(2))
    with pytest.raises(ValueError, match="exceeds the 1200 samples"):
        EncodingMap("uniform", 2000).fit(small)
    m = EncodingMap("dmd-som", 10).fit(small)      # n_w capped at n_s - 1 = 4
    assert m.n_w <= 4 and len(m.sample_indices) == 10


def test_save_load_and_corrupt_database(tmp_path):
    db = _db(6)
    p = db.save(tmp_path / "db.npz")
    back = FaultDatabase.load(p)
    np.testing.assert_array_equal(back.Y, db.Y)
    np.testing.assert_array_equal(back.K, db.K)
    assert back.metadata() == db.metadata()
    (tmp_path / "bad.npz").write_bytes(p.read_bytes()[:500])
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        FaultDatabase.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a mfdi-fault-database file"):
        FaultDatabase.load(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError):
        FaultDatabase.load(tmp_path / "missing.npz")


# -- building: parallel, resumable (stand-in simulator, in-process) ------------------------------
class FakeSimulator:
    """Replaces the HF chunk simulation; counts calls, can fail or return NaN rows."""

    def __init__(self, fail_on_call: int | None = None, nan_row: float | None = None):
        self.calls = 0
        self.fail_on_call = fail_on_call
        self.nan_row = nan_row

    def __call__(self, task):
        K, manoeuvre, fidelity = task
        self.calls += 1
        if self.fail_on_call is not None and self.calls == self.fail_on_call:
            raise KeyboardInterrupt("simulated interruption")
        out = _signals(K)
        if self.nan_row is not None:
            out[np.isclose(K[:, 0], self.nan_row)] = np.nan
        return out


def test_build_database_resumes_after_interruption(tmp_path, monkeypatch):
    path = tmp_path / "db.npz"
    partial = tmp_path / "db.npz.partial.npz"
    monkeypatch.setattr(dbmod, "_simulate_chunk", FakeSimulator(fail_on_call=3))
    with pytest.raises(KeyboardInterrupt):
        build_database("default", 10, seed=0, workers=1, path=path, chunk_size=2)
    assert partial.exists() and not path.exists()
    with np.load(partial) as z:
        assert z["done"].sum() == 4                     # two chunks of two kept
    sim = FakeSimulator()
    monkeypatch.setattr(dbmod, "_simulate_chunk", sim)
    db = build_database("default", 10, seed=0, workers=1, path=path, chunk_size=2)
    assert sim.calls == 3                               # only the 6 missing signals
    assert path.exists() and not partial.exists()
    ref = build_database("default", 10, seed=0, workers=1, chunk_size=2)
    np.testing.assert_array_equal(db.Y, ref.Y)
    np.testing.assert_array_equal(db.K, ref.K)
    assert db.manoeuvre == "default@1" and db.seed == 0 and db.n_s == 10
    sim.calls = 0                                       # complete file: reused as is
    again = build_database("default", 10, seed=0, workers=1, path=path, chunk_size=2)
    assert sim.calls == 0 and np.array_equal(again.Y, db.Y)
    with pytest.raises(ValueError, match="other settings"):
        build_database("default", 10, seed=1, workers=1, path=path)


def test_build_database_keeps_good_results_when_a_simulation_is_nan(tmp_path, monkeypatch):
    from mfdi_core.sampling import scaled_lhs

    K = scaled_lhs(6, seed=0)
    monkeypatch.setattr(dbmod, "_simulate_chunk", FakeSimulator(nan_row=K[4, 0]))
    path = tmp_path / "db.npz"
    with pytest.raises(ValueError, match=r"NaN/inf signals for design rows \[4\].*5 good"):
        build_database("default", 6, seed=0, workers=1, path=path, chunk_size=2)
    with np.load(tmp_path / "db.npz.partial.npz") as z:
        assert z["done"].tolist() == [True, True, True, True, False, True]


def test_build_database_real_model_independent_of_workers():
    a = build_database("default", 4, seed=3, workers=1, chunk_size=2)
    b = build_database("default", 4, seed=3, workers=2, chunk_size=2)
    np.testing.assert_array_equal(a.Y, b.Y)
    from mfdi_core.ema import MODEL_VERSION

    assert a.model_version == MODEL_VERSION and a.Y.shape == (1200, 4)
    assert np.isfinite(a.Y).all() and a.Y.std() > 0
