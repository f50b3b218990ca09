"""The shipped default encoding map is what ``mfdi build-map`` produces (with the HF model)."""
from __future__ import annotations

import numpy as np
import pytest

from mfdi_core.cli import main
from mfdi_core.compression import EncodingMap, default_map_path, load_default_map

REBUILD = ("mfdi build-map --manoeuvre default --samples 100 --seed 0 "
           "--out mfdi_core/data/encoding_map_default.json")


@pytest.fixture(scope="module")
def shipped() -> EncodingMap:
    return load_default_map()


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory):
    """Two reduced-size rebuilds through the CLI (12 HF simulations, 1 and 2 workers)."""
    d = tmp_path_factory.mktemp("maps")
    paths = []
    for workers in ("1", "2"):
        p = d / f"map-w{workers}.json"
        assert main(["build-map", "--manoeuvre", "default", "--samples", "12", "--seed", "0",
                     "--workers", workers, "--out", str(p)]) == 0
        paths.append(p)
    return paths


def test_shipped_map_describes_the_default_manoeuvre(shipped):
    from mfdi_core.ema.manoeuvre import get_manoeuvre

    man = get_manoeuvre("default")
    assert shipped.manoeuvre == man.key
    assert shipped.sample_rate_hz == man.output_rate_hz
    assert shipped.n_samples == man.n_samples
    assert shipped.selector == "dmd-som"
    d = shipped.definition["database"]
    assert (d["n_s"], d["seed"], d["fidelity"]) == (100, 0, "hf")
    assert shipped.sample_indices.dtype == np.int64 and len(shipped.sample_indices) >= 7


def test_shipped_map_matches_the_current_model(shipped):
    from mfdi_core.compression.database import model_identity

    phash, version = model_identity()
    d = shipped.definition["database"]
    assert (d["parameter_hash"], d["model_version"]) == (phash, version), (
        f"the shipped encoding map is stale (built for model {d['model_version']}, parameters "
        f"{d['parameter_hash'][:12]}; installed: {version}, {phash[:12]}); rebuild it: {REBUILD}")


def test_build_map_is_deterministic_and_uses_the_shipped_settings(shipped, rebuilt):
    a, b = rebuilt
    assert a.read_bytes() == b.read_bytes()          # bit for bit, whatever the workers
    small = EncodingMap.load(a)
    assert small.definition["config"] == shipped.definition["config"]
    ds, dm = small.definition["database"], shipped.definition["database"]
    assert {k: v for k, v in ds.items() if k != "n_s"} == \
        {k: v for k, v in dm.items() if k != "n_s"}
    assert ds["n_s"] == 12


def test_full_rebuild_reproduces_the_shipped_file(tmp_path):
    out = tmp_path / "map.json"
    assert main(["build-map", "--manoeuvre", "default", "--samples", "100", "--seed", "0",
                 "--out", str(out)]) == 0
    with open(default_map_path(), "rb") as fh:
        assert out.read_bytes() == fh.read(), f"shipped map differs; rebuild it: {REBUILD}"


def test_shipped_map_encodes_hf_signals_and_refuses_others(shipped):
    from mfdi_core.ema import simulate

    res = simulate(np.full(7, 0.1), fidelity="hf", manoeuvre="default")
    y = shipped.transform(res.current, manoeuvre=res.manoeuvre, sample_rate_hz=2000.0)
    np.testing.assert_array_equal(y, res.current[shipped.sample_indices])
    assert shipped.transform(res.current, manoeuvre="default").shape == y.shape
    with pytest.raises(ValueError, match="built for 'default@1'"):
        shipped.transform(res.current, manoeuvre="chirp")
    other = simulate(np.full(7, 0.1), fidelity="lf", manoeuvre="chirp")
    with pytest.raises(ValueError, match="expects 1200 samples of manoeuvre default@1"):
        shipped.transform(other.current)
