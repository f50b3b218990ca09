"""The diagnosis node's raw currents alone (mfdi_ros.raw_currents, no node): real StatorCurrents
messages through the one manoeuvre intake, kept by id, waited for at most the time-out."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from mfdi_msgs.msg import StatorCurrents

from mfdi_core.bags.stream import ManoeuvreAssembler, chunk_signal
from mfdi_core.compression import load_default_map
from mfdi_core.ema import simulate
from mfdi_core.fdi.diagnoser import local_observation
from mfdi_ros.node_common import chunk_to_msg
from mfdi_ros.raw_currents import RAW_TIMEOUT_S, RawCurrents


@pytest.fixture(scope="module")
def sim_and_full():
    emap = load_default_map()
    sim = simulate([0.3, 0, 0, 0, 0, 0, 0], fidelity="hf", noise_std=0.02, seed=3,
                   realisation=812_000_003)
    return sim, local_observation("full", emap)


def _send(raw, sim, mid):
    for chunk in chunk_signal(sim, 50, manoeuvre_id=mid):
        raw.add_message(chunk_to_msg(chunk, StatorCurrents))


def _expected(sim, full):
    columns = {"current": sim.current, "phase_a": sim.phase_currents[:, 0],
               "phase_b": sim.phase_currents[:, 1], "phase_c": sim.phase_currents[:, 2]}
    return np.concatenate([np.asarray(columns[c], float) for c in full.channels])


def test_a_streamed_manoeuvre_gives_every_sample_of_its_channels(sim_and_full):
    sim, full = sim_and_full
    raw = RawCurrents(full)
    assert raw.intake.timeout_s == RAW_TIMEOUT_S
    _send(raw, sim, 5)
    got = raw.values_for((5,))
    assert got.shape == (1, full.n_samples * len(full.channels))
    np.testing.assert_allclose(got[0], _expected(sim, full))
    # the same manoeuvre handed over whole goes through the same intake
    done = []
    asm = ManoeuvreAssembler()
    for chunk in chunk_signal(sim, 50, manoeuvre_id=6):
        done += asm.add(chunk)
    other = RawCurrents(full)
    other.add_manoeuvre(done[0])
    np.testing.assert_allclose(other.values_for((6,))[0], got[0])


def test_missing_rows_time_out_and_a_stop_ends_the_wait(sim_and_full):
    sim, full = sim_and_full
    raw = RawCurrents(full, timeout_s=0.2)
    _send(raw, sim, 1)
    assert raw.values_for((1, 2)) is None  # 2 never came: None after the time-out
    stop = threading.Event()
    stop.set()
    assert raw.values_for((2,), stop) is None
    np.testing.assert_allclose(raw.values_for((1,))[0], _expected(sim, full))


def test_only_the_newest_are_kept_and_bad_chunks_lose_nothing(sim_and_full):
    sim, full = sim_and_full
    raw = RawCurrents(full, timeout_s=0.2, keep=2)
    for mid in (1, 2, 3):
        _send(raw, sim, mid)
    assert list(raw.values) == [2, 3]
    bad = chunk_signal(sim, 50, manoeuvre_id=4)[0]
    bad.phase_a = bad.phase_a[:10]  # arrays of unequal length: a malformed chunk
    raw.add_message(chunk_to_msg(bad, StatorCurrents))
    assert list(raw.values) == [2, 3] and raw.values_for((4,)) is None
    _send(raw, sim, 5)  # the next manoeuvre is taken as usual
    assert list(raw.values) == [3, 5]
