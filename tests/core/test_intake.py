"""The one manoeuvre intake (mfdi_core.bags.intake, no ROS): chunks in, manoeuvres with the
values of every observation, or rejections with their reasons, out."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from mfdi_core.bags.intake import (
    BASELINE,
    CHUNK,
    DROPPED,
    INCOMPLETE,
    ManoeuvreIntake,
    ReadyManoeuvre,
    Rejection,
)
from mfdi_core.bags.stream import chunk_signal
from mfdi_core.compression import load_default_map
from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema.params import default_parameters, parameter_hash
from mfdi_core.fdi.baseline import HealthyBaseline

RATE = 2000.0
N = 1200  # samples of the default manoeuvre at RATE (the shipped map's)
OFFSET = 0.1


@pytest.fixture(scope="module")
def encoding_map():
    return load_default_map()


def _signal(seed: int = 0, n: int = N) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    return SimpleNamespace(t=t, current=rng.normal(size=n), phase_currents=rng.normal(size=(n, 3)),
                           position_command=np.sin(t), position=np.cos(t), manoeuvre="default@1")


def _chunks(mid: int, seed: int = 0, **kw):
    return chunk_signal(_signal(seed, kw.pop("n", N)), 100, manoeuvre_id=mid,
                        sample_rate_hz=RATE, **kw)


def _feed(intake: ManoeuvreIntake, chunks, now: float = 0.0) -> list:
    out = []
    for c in chunks:
        out += intake.add(c, now=now)
    return out


def _baseline(**changes) -> HealthyBaseline:
    d = {c: np.full(N, OFFSET) for c in ("current", "phase_a", "phase_b", "phase_c")}
    b = HealthyBaseline(manoeuvre="default", sample_rate_hz=RATE, discrepancy=d,
                        variance={"current": 1e-3, "phase": 1e-3}, manoeuvres=4, model_runs=64,
                        chi2={"current": 1e4, "phase": 3e4}, dof={"current": N, "phase": 3 * N},
                        applied=True, parameter_hash=parameter_hash(default_parameters()))
    return dataclasses.replace(b, **changes)


def test_out_of_order_chunks_give_every_observation_after_the_baseline(encoding_map):
    full = FullSignal.of("default", ("current", "phase_a"))
    intake = ManoeuvreIntake({"map": encoding_map, "full": full}, baseline=_baseline())
    chunks = _chunks(3)
    # reversed, the last one twice, then two chunks after completion
    out = _feed(intake, [chunks[-1], *chunks[::-1], *chunks[:2]])
    (ready,) = out
    assert isinstance(ready, ReadyManoeuvre) and ready.manoeuvre_id == 3
    sig = _signal()
    np.testing.assert_allclose(ready.manoeuvre.equivalent_current, sig.current - OFFSET)
    np.testing.assert_allclose(ready.values["map"],
                               (sig.current - OFFSET)[np.asarray(encoding_map.sample_indices)])
    np.testing.assert_allclose(ready.values["full"], np.concatenate(
        [sig.current - OFFSET, sig.phase_currents[:, 0] - OFFSET]))
    stats = intake.stats
    assert (stats["duplicates"], stats["late"], stats["completed"]) == (1, 2, 1)
    assert intake.pending_ids == []


def test_without_observations_the_manoeuvre_comes_out_as_recorded():
    (ready,) = _feed(ManoeuvreIntake(), _chunks(1))
    assert ready.values == {}
    np.testing.assert_array_equal(ready.manoeuvre.phase_currents, _signal().phase_currents)


def test_a_bad_chunk_is_rejected_with_its_reason_and_the_manoeuvre_still_completes(
        encoding_map):
    intake = ManoeuvreIntake({"map": encoding_map})
    chunks = _chunks(5)
    bad = dataclasses.replace(chunks[4], phase_b=np.full(len(chunks[4]), np.nan))
    out = _feed(intake, [chunks[0], bad, *chunks[1:]])
    rejection, ready = out
    assert isinstance(rejection, Rejection) and rejection.step == CHUNK
    assert rejection.first_sample == 400 and rejection.manoeuvre_id == 5
    assert "non-finite" in rejection.reason and "phase_b" in rejection.reason
    assert isinstance(ready, ReadyManoeuvre) and ready.manoeuvre_id == 5


def test_one_time_out_drops_a_stalled_manoeuvre_and_can_be_changed():
    intake = ManoeuvreIntake(timeout_s=1.0)
    assert _feed(intake, _chunks(2)[:5], now=10.0) == []
    assert intake.expire(now=10.9) == [] and intake.pending_ids == [2]
    intake.timeout_s = 0.5
    (drop,) = intake.expire(now=10.9)
    assert drop.step == DROPPED and "timeout" in drop.reason and "0.5 s" in drop.reason
    assert (drop.received_samples, drop.total_samples) == (500, N)
    assert intake.add(_chunks(2)[5], now=11.0) == []  # late chunk of a dropped manoeuvre
    with pytest.raises(ValueError, match="timeout_s"):
        intake.timeout_s = 0.0
    with pytest.raises(ValueError, match="timeout_s"):
        ManoeuvreIntake(timeout_s=-1.0)


def test_an_observation_that_refuses_the_manoeuvre_rejects_it_by_name(encoding_map):
    full = FullSignal.of("default")
    intake = ManoeuvreIntake({"map": encoding_map, "full": full})
    short = _feed(intake, _chunks(1, n=N - 100))  # complete at its own total, 1100 samples
    (rejection,) = short
    assert rejection.step == "map" and "1200 samples" in rejection.reason
    intake = ManoeuvreIntake({"full": full, "map": encoding_map})
    (rejection,) = _feed(intake, _chunks(1, n=N - 100))  # the first refusal is reported
    assert rejection.step == "full" and "needs 1200 samples" in rejection.reason
    (ready,) = _feed(intake, _chunks(2))  # the next manoeuvre is not affected
    assert sorted(ready.values) == ["full", "map"]


def test_a_manoeuvre_the_baseline_does_not_fit_is_rejected(encoding_map):
    intake = ManoeuvreIntake({"map": encoding_map}, baseline=_baseline(sample_rate_hz=1000.0))
    (rejection,) = _feed(intake, _chunks(4))
    assert rejection.step == BASELINE and "at 1000 Hz" in rejection.reason


def test_finish_reports_the_incomplete_ones_and_unknown_totals_use_the_catalogue():
    intake = ManoeuvreIntake()
    partial = _chunks(1)[:3]
    unknown = [dataclasses.replace(c, total_samples=0) for c in _chunks(2)]
    out = _feed(intake, partial + unknown)
    assert [r.manoeuvre_id for r in out] == [2]  # completed at the default's 1200 samples
    assert out[0].manoeuvre.n_samples == N
    (rest,) = intake.finish()
    assert rest.step == INCOMPLETE and rest.manoeuvre_id == 1
    assert (rest.received_samples, rest.total_samples) == (300, N)
    assert intake.pending_ids == [] and intake.finish() == []


def test_messages_are_taken_as_chunks():
    chunk = _chunks(9, n=100)[0]
    stamp = SimpleNamespace(sec=1, nanosec=5)
    msg = SimpleNamespace(header=SimpleNamespace(stamp=stamp), manoeuvre_id=9, first_sample=0,
                          sample_rate_hz=RATE, manoeuvre="default@1", total_samples=100,
                          **chunk.arrays())
    (ready,) = ManoeuvreIntake().add_message(msg, now=0.0)
    assert ready.manoeuvre.stamp_ns == 1_000_000_005
    np.testing.assert_array_equal(ready.manoeuvre.position, chunk.position)
