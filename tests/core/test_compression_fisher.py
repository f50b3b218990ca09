"""Fisher-information (D-optimal) selector and the multi-channel ChannelMap."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from mfdi_core.compression import (
    ChannelMap,
    EncodingMap,
    FaultDatabase,
    JacobianSet,
    load_map,
)
from mfdi_core.compression.channel_map import split_points
from mfdi_core.compression.channels import FullSignal, parse_channels
from mfdi_core.compression.fisher import (
    fisher_logdet,
    greedy_d_optimal,
    information_matrices,
    regularisation,
)

N_E = 1200
CHANS = ("current", "phase_a", "phase_b")
#: Start (row of the I+A+B vector) of the informative window of each fault component.
WINDOWS = (100, 300, N_E + 400, 2 * N_E + 700, N_E + 900, 2 * N_E + 50, 800)


# -- the greedy D-optimal selector ------------------------------------------------------------
def test_greedy_picks_the_obviously_informative_values():
    rng = np.random.default_rng(0)
    n, p = 200, 3
    J = 1e-3 * rng.standard_normal((4, n, p))          # 4 training faults, weak values
    strong = {17: 0, 90: 1, 150: 2}                     # one strong value per parameter
    for i, j in strong.items():
        J[:, i, j] = 5.0
    sel = greedy_d_optimal(J, 0.1, 3)
    assert sorted(sel.order.tolist()) == sorted(strong)
    # a large-but-redundant value (same direction as 17) is worth less than a new direction
    J[:, 18, 0] = 4.0
    assert 18 not in greedy_d_optimal(J, 0.1, 3).order.tolist()
    # the noise sd weights the choice: make value 90 noisy and its twin 91 quiet
    J[:, 91, 1] = 4.0
    sd = np.full(n, 0.1)
    sd[90] = 1.0
    assert 91 in greedy_d_optimal(J, sd, 3).order.tolist()


def _brute_force(A: np.ndarray, eps: float, n: int) -> tuple[float, tuple[int, ...]]:
    p = A.shape[1]
    best = (-np.inf, ())
    for S in itertools.combinations(range(A.shape[0]), n):
        v = np.linalg.slogdet(eps * np.eye(p) + A[list(S)].sum(axis=0))[1]
        if v > best[0] + 1e-12:
            best = (v, S)
    return best


def test_greedy_matches_brute_force_on_a_tiny_problem():
    # p = 2, 6 candidates: the optimum of 2 is the strongest value of each direction
    J = np.array([[3.0, 0.0], [0.0, 2.0], [1.0, 0.0], [0.0, 1.0], [0.6, 0.6], [1.2, 1.1]])
    A = information_matrices(J, 1.0)
    eps = regularisation(A)
    for n in (1, 2, 3):
        sel = greedy_d_optimal(J, 1.0, n)
        opt, S = _brute_force(A, eps, n)
        assert tuple(sel.indices.tolist()) == S
        assert sel.logdet[-1] == pytest.approx(opt, abs=1e-9)


def test_greedy_reaches_the_submodular_guarantee_and_equals_a_naive_greedy():
    rng = np.random.default_rng(1)
    for _ in range(10):
        J = rng.standard_normal((2, 9, 3)) * rng.uniform(0.1, 2.0, size=(1, 9, 1))
        sd = rng.uniform(0.5, 2.0, size=9)
        A = information_matrices(J, sd)
        eps = regularisation(A)
        sel = greedy_d_optimal(J, sd, 4)
        opt, _ = _brute_force(A, eps, 4)
        base = 3 * np.log(eps)
        assert sel.logdet[-1] - base >= (1 - 1 / np.e) * (opt - base) - 1e-9
        # naive greedy: recompute log det from scratch for every candidate
        S: list[int] = []
        for _m in range(4):
            gains = [(-np.inf if i in S else
                      np.linalg.slogdet(eps * np.eye(3) + A[S + [i]].sum(axis=0))[1])
                     for i in range(9)]
            S.append(int(np.argmax(gains)))
        assert sel.order.tolist() == S


def test_logdet_is_monotone_in_n_and_picks_are_nested():
    rng = np.random.default_rng(2)
    J = rng.standard_normal((3, 150, 7))
    sd = rng.uniform(0.05, 0.2, 150)
    sel = greedy_d_optimal(J, sd, 60)
    assert np.all(np.diff(sel.logdet) >= -1e-12)
    assert sel.logdet[0] >= sel.logdet0
    for m in (1, 7, 25, 60):
        assert fisher_logdet(J, sd, sel.order[:m]) == pytest.approx(sel.logdet[m - 1], abs=1e-8)
    assert greedy_d_optimal(J, sd, 25).order.tolist() == sel.order[:25].tolist()
    # candidates restrict the choice
    mask = np.zeros(150, bool)
    mask[::2] = True
    assert (greedy_d_optimal(J, sd, 10, candidates=mask).order % 2 == 0).all()


def test_greedy_refuses_bad_input():
    J = np.ones((10, 2))
    with pytest.raises(ValueError, match="n_points"):
        greedy_d_optimal(J, 1.0, 11)
    with pytest.raises(ValueError, match="sd"):
        greedy_d_optimal(J, np.zeros(10), 2)
    with pytest.raises(ValueError, match="NaN"):
        greedy_d_optimal(np.full((10, 2), np.nan), 1.0, 2)
    with pytest.raises(ValueError, match="shape"):
        greedy_d_optimal(np.ones(10), 1.0, 2)


# -- ChannelMap ----------------------------------------------------------------------------------
def synthetic_jacobians(n_faults: int = 2, seed: int = 0) -> JacobianSet:
    """Jacobians of the default manoeuvre's I + A + B with known informative windows."""
    rng = np.random.default_rng(seed)
    J = 0.05 * rng.standard_normal((n_faults, 3 * N_E, 7))
    for j, start in enumerate(WINDOWS):      # 10 strong values per fault component
        J[:, start:start + 10, j] += 3.0
    return JacobianSet(K=np.full((n_faults, 7), 0.1), J=J, manoeuvre="default@1",
                       channels=CHANS, n_samples=N_E, step=0.03, realisations=2, seed=seed,
                       parameter_hash="synthetic", model_version="synthetic")


@pytest.fixture(scope="module")
def jset() -> JacobianSet:
    return synthetic_jacobians()


@pytest.fixture(scope="module")
def fmap(jset) -> ChannelMap:
    return ChannelMap("fisher", 70, channels=CHANS).fit(jset)


@pytest.fixture(scope="module")
def run():
    from mfdi_core.ema import simulate

    return simulate([0.2, 0.1, 0.15, 0.05, 0.0, 0.1, 0.5], "hf", realisation=1)


def test_fisher_map_uses_the_informative_windows(fmap):
    idx = fmap.sample_indices
    assert set(idx) == set(CHANS) and fmap.n_points == 70
    rows = np.sort(np.concatenate([np.arange(w, w + 10) for w in WINDOWS]))
    assert np.array_equal(np.sort(fmap.rows_in(CHANS)), rows)      # exactly the 70 strong values
    assert [len(idx[c]) for c in CHANS] == [30, 20, 20]
    assert fmap.value_channels == ["current"] * 30 + ["phase"] * 40
    assert fmap.manoeuvre == "default@1" and fmap.params_hash == "synthetic"
    assert len(fmap.map_id) == 16 and fmap.definition["config"]["selector"] == "fisher"
    assert sum(fmap.diagnostics["points_per_channel"].values()) == 70


def test_save_load_round_trip_byte_for_byte_and_rebuild(tmp_path, jset, fmap):
    a = fmap.save(tmp_path / "a.json")
    m = ChannelMap.load(a)
    b = m.save(tmp_path / "b.json")
    assert a.read_bytes() == b.read_bytes()
    assert m.map_id == fmap.map_id and m.value_sources == fmap.value_sources
    c = ChannelMap("fisher", 70, channels=list(reversed(CHANS))).fit(jset).save(tmp_path / "c")
    assert c.read_bytes() == a.read_bytes()       # same settings, same bytes (canonical order)
    assert isinstance(load_map(a), ChannelMap)
    doc = json.loads(a.read_text())
    assert doc["format"] == "mfdi-channel-map" and doc["format_version"] == 1
    d = ChannelMap("fisher", 69, channels=CHANS).fit(jset)
    assert d.map_id != fmap.map_id


def test_corrupt_or_foreign_files_are_refused(tmp_path, fmap):
    p = fmap.save(tmp_path / "m.json")
    doc = json.loads(p.read_text())
    doc["definition"]["sample_indices"]["current"][0] += 1
    (tmp_path / "edited.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="checksum"):
        ChannelMap.load(tmp_path / "edited.json")
    doc = json.loads(p.read_text())
    doc["format_version"] = 99
    (tmp_path / "v99.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="format version"):
        ChannelMap.load(tmp_path / "v99.json")
    with pytest.raises(ValueError, match="ChannelMap.load"):
        EncodingMap.load(p)                      # I-only loader names the right one
    (tmp_path / "junk.json").write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        ChannelMap.load(tmp_path / "junk.json")
    with pytest.raises(FileNotFoundError):
        ChannelMap.load(tmp_path / "missing.json")


def test_observe_equals_transform_channels_on_a_simulation(fmap, run):
    a = fmap.observe(run)
    b = fmap.transform_channels(current=run.current, phase_a=run.phase_currents[:, 0],
                                phase_b=run.phase_currents[:, 1], manoeuvre="default",
                                sample_rate_hz=2000.0)
    assert a.shape == (70,) and np.array_equal(a, b)
    idx = fmap.sample_indices
    assert np.array_equal(a[:len(idx["current"])], run.current[idx["current"]])
    # a batch of signals
    batch = fmap.transform_channels(np.stack([run.current] * 2),
                                    np.stack([run.phase_currents[:, 0]] * 2),
                                    np.stack([run.phase_currents[:, 1]] * 2))
    assert batch.shape == (2, 70) and np.array_equal(batch[1], a)
    # the full signal observation is the concatenation of the channels
    full = FullSignal.of("default", CHANS).observe(run)
    assert np.array_equal(full[fmap.rows_in(CHANS)], a)


def test_bad_signals_and_channels_raise_clear_errors(fmap, run):
    cur, pa, pb = run.current, run.phase_currents[:, 0], run.phase_currents[:, 1]
    with pytest.raises(ValueError, match="expects 1200 samples"):
        fmap.transform_channels(cur[:-1], pa, pb)
    with pytest.raises(ValueError, match="phase_b"):
        fmap.transform_channels(cur, pa, pb[:1000])
    with pytest.raises(ValueError, match="manoeuvre"):
        fmap.transform_channels(cur, pa, pb, manoeuvre="other@1")
    with pytest.raises(ValueError, match="Hz"):
        fmap.transform_channels(cur, pa, pb, sample_rate_hz=1000.0)
    with pytest.raises(ValueError, match="needs channel"):
        fmap.transform_channels(current=cur)
    bad = cur.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fmap.transform_channels(bad, pa, pb)
    with pytest.raises(ValueError, match="unknown channel"):
        fmap.transform_dict({"current": cur, "phase_a": pa, "phase_b": pb, "phase_d": pb})
    with pytest.raises(ValueError, match="unknown channel"):
        ChannelMap("fisher", 10, channels="current,torque")
    with pytest.raises(ValueError, match="unknown channel"):
        parse_channels(["phase_x"])
    with pytest.raises(ValueError, match="more than once"):
        parse_channels("current,current")
    with pytest.raises(ValueError, match="transform_channels"):
        fmap.transform(cur)                       # a multi-channel map has no one-signal transform
    lf = type("R", (), {"manoeuvre": "default@1", "current": cur, "phase_currents": None,
                        "fidelity": "lf"})()
    with pytest.raises(ValueError, match="phase currents"):
        fmap.observe(lf)
    other = type("R", (), {"manoeuvre": "sine@1", "current": cur,
                           "phase_currents": run.phase_currents, "fidelity": "hf"})()
    with pytest.raises(ValueError, match="manoeuvre"):
        fmap.observe(other)
    with pytest.raises(ValueError, match="not fitted"):
        ChannelMap("fisher", 10).observe(run)
    with pytest.raises(ValueError, match="exceeds"):
        ChannelMap("fisher", 5000).fit(synthetic_jacobians(1))


def test_current_only_fisher_map_behaves_like_an_encoding_map(jset, run):
    m = ChannelMap("fisher", 12, channels="current").fit(jset)
    assert m.used_channels == ("current",) and set(m.value_channels) == {"current"}
    assert np.array_equal(m.transform(run.current, manoeuvre="default"),
                          run.current[m.sample_indices["current"]])
    assert np.array_equal(m.observe(run), m.transform(run.current))


def _synthetic_db(channel_shift: float, seed: int = 0) -> FaultDatabase:
    from mfdi_core.sampling import scaled_lhs

    K = scaled_lhs(12, seed=seed)
    t = (np.arange(N_E) + 0.5) / 2000.0
    rng = np.random.default_rng(seed)
    Y = np.array([np.sin(2 * np.pi * (3 + channel_shift) * t) * (1 + k[0]) + k[2]
                  * np.exp(-((t - 0.2 - 0.05 * channel_shift) / 0.01) ** 2)
                  + 0.01 * rng.standard_normal(N_E) for k in K]).T
    return FaultDatabase(K=K, Y=Y, x=t, manoeuvre="default@1", sample_rate_hz=2000.0,
                         parameter_hash="synthetic", model_version="synthetic", seed=seed)


def test_per_channel_selectors_split_the_points_and_match_encoding_map(tmp_path):
    dbs = {c: _synthetic_db(i) for i, c in enumerate(CHANS)}
    assert split_points(40, 3) == [14, 13, 13]
    for sel in ("dmd-som", "uniform", "qdeim"):
        n = 10 if sel == "qdeim" else 40
        m = ChannelMap(sel, n, channels=CHANS).fit(dbs)
        for c, n_c in zip(CHANS, split_points(n, 3), strict=True):
            ref = EncodingMap(sel, n_c).fit(dbs[c]).sample_indices
            assert np.array_equal(m.sample_indices[c], ref)
        p = m.save(tmp_path / f"{sel}.json")
        assert ChannelMap.load(p).save(tmp_path / f"{sel}-2.json").read_bytes() == p.read_bytes()
    with pytest.raises(ValueError, match="no fault database"):
        ChannelMap("uniform", 30, channels=CHANS).fit({"current": dbs["current"]})
    with pytest.raises(TypeError, match="JacobianSet"):
        ChannelMap("fisher", 30).fit(dbs)


def test_jacobian_set_round_trip_and_select(tmp_path, jset):
    p = jset.save(tmp_path / "j.npz")
    back = JacobianSet.load(p)
    assert np.array_equal(back.J, jset.J) and back.channels == CHANS
    sub = jset.select("phase_a")
    assert sub.J.shape == (2, N_E, 7)
    assert np.array_equal(sub.J, jset.J[:, N_E:2 * N_E])
    with pytest.raises(ValueError, match="not phase_c"):
        jset.select("phase_c")


def test_build_map_cli_fisher_is_deterministic(tmp_path):
    """Two tiny fisher builds through the CLI (2 faults, 1 realisation), 1 and 2 workers."""
    from mfdi_core.cli import main

    paths = []
    for w in ("1", "2"):
        p = tmp_path / f"f{w}.json"
        assert main(["build-map", "--selector", "fisher", "--channels",
                     "current,phase_a,phase_b", "--points", "20", "--fisher-faults", "2",
                     "--realisations", "1", "--workers", w, "--out", str(p),
                     "--jacobians", str(tmp_path / f"j{w}.npz")]) == 0
        paths.append(p)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    m = ChannelMap.load(paths[0])
    assert m.n_points == 20 and m.definition["training"]["n_faults"] == 2
    # resumed from the cached Jacobians: same bytes again
    p3 = tmp_path / "f3.json"
    assert main(["build-map", "--selector", "fisher", "--channels", "current,phase_a,phase_b",
                 "--points", "20", "--fisher-faults", "2", "--realisations", "1",
                 "--workers", "2", "--out", str(p3), "--jacobians",
                 str(tmp_path / "j1.npz")]) == 0
    assert p3.read_bytes() == paths[0].read_bytes()
    assert main(["build-map", "--selector", "fisher", "--channels", "current,bogus",
                 "--out", str(tmp_path / "x.json")]) != 0
