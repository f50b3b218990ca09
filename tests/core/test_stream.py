"""Chunking and reassembly of diagnostic manoeuvres (mfdi_core.bags.stream, no ROS)."""
from __future__ import annotations

import random
from types import SimpleNamespace

import numpy as np
import pytest

from mfdi_core.bags.stream import (
    Chunk,
    CompletedManoeuvre,
    DroppedManoeuvre,
    ManoeuvreAssembler,
    chunk_signal,
    validate_chunk,
)

RATE = 2000.0


def _signal(n: int = 1200, seed: int = 0) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    phases = rng.normal(size=(n, 3))
    return SimpleNamespace(t=t, current=rng.normal(size=n), phase_currents=phases,
                           position_command=np.sin(t), position=np.cos(t), manoeuvre="default@1")


def _assemble(chunks, asm=None):
    asm = asm or ManoeuvreAssembler(timeout_s=1.0)
    out = []
    for c in chunks:
        out += asm.add(c, now=0.0)
    return out, asm


def test_chunk_signal_mirrors_message_fields():
    sig = _signal(1201)
    chunks = chunk_signal(sig, chunk_size=50, manoeuvre_id=7, start_ns=10**9)
    assert len(chunks) == 25 and len(chunks[-1]) == 1
    c = chunks[3]
    assert (c.manoeuvre_id, c.first_sample, c.total_samples, c.manoeuvre) == (7, 150, 1201,
                                                                            "default@1")
    assert c.sample_rate_hz == pytest.approx(RATE)
    assert c.stamp_ns == 10**9 + int(round(150 / RATE * 1e9))
    np.testing.assert_array_equal(c.phase_b, sig.phase_currents[150:200, 1])


def test_chunk_signal_from_mapping_and_bad_shapes():
    sig = _signal(100)
    d = dict(equivalent_current=sig.current, phase_a=sig.phase_currents[:, 0],
             phase_b=sig.phase_currents[:, 1], phase_c=sig.phase_currents[:, 2],
             position_command=sig.position_command, position=sig.position)
    chunks = chunk_signal(d, 30, sample_rate_hz=RATE, manoeuvre="x@1")
    assert [c.first_sample for c in chunks] == [0, 30, 60, 90]
    with pytest.raises(ValueError, match="sample_rate_hz"):
        chunk_signal(d, 30)
    d["position"] = d["position"][:-1]
    with pytest.raises(ValueError, match="position"):
        chunk_signal(d, 30, sample_rate_hz=RATE)
    with pytest.raises(ValueError, match="chunk_size"):
        chunk_signal(sig, 0)


def test_roundtrip_in_order():
    sig = _signal()
    out, asm = _assemble(chunk_signal(sig, 50, manoeuvre_id=1))
    assert len(out) == 1 and isinstance(out[0], CompletedManoeuvre)
    m = out[0]
    assert (m.manoeuvre_id, m.manoeuvre, m.n_samples, m.n_chunks) == (1, "default@1", 1200, 24)
    np.testing.assert_array_equal(m.equivalent_current, sig.current)
    np.testing.assert_array_equal(m.phase_currents, sig.phase_currents)
    np.testing.assert_array_equal(m.position, sig.position)
    assert asm.pending_ids == []


def test_out_of_order_and_duplicates():
    sig = _signal()
    chunks = chunk_signal(sig, 50, manoeuvre_id=2)
    shuffled = chunks + chunks[5:9] + chunks[:1]
    random.Random(3).shuffle(shuffled)
    # the completing chunk must be the last new one; put stragglers after it as late duplicates
    out, asm = _assemble(shuffled + chunks[:3])
    done = [o for o in out if isinstance(o, CompletedManoeuvre)]
    assert len(done) == 1
    np.testing.assert_array_equal(done[0].equivalent_current, sig.current)
    assert asm.stats["duplicates"] + asm.stats["late"] == 8
    assert asm.stats["completed"] == 1 and asm.pending_ids == []


def test_conflicting_duplicate_rejected_without_losing_manoeuvre():
    sig = _signal()
    chunks = chunk_signal(sig, 50, manoeuvre_id=3)
    asm = ManoeuvreAssembler(timeout_s=1.0)
    asm.add(chunks[0], now=0)
    bad = chunk_signal(_signal(seed=9), 50, manoeuvre_id=3)[0]
    with pytest.raises(ValueError, match="different samples"):
        asm.add(bad, now=0)
    out = []
    for c in chunks[1:]:
        out += asm.add(c, now=0)
    assert len(out) == 1
    np.testing.assert_array_equal(out[0].equivalent_current, sig.current)


def _mutate(chunk: Chunk, **kw) -> Chunk:
    d = dict(chunk.__dict__)
    d.update(kw)
    return Chunk(**d)


@pytest.mark.parametrize("kw, match", [
    (dict(phase_b=np.zeros(49)), "unequal array lengths"),
    (dict(equivalent_current=np.full(50, np.nan)), "non-finite"),
    (dict(position=np.r_[np.zeros(49), np.inf]), "non-finite"),
    (dict(sample_rate_hz=0.0), "sample_rate_hz"),
    (dict(sample_rate_hz=float("nan")), "sample_rate_hz"),
    (dict(manoeuvre_id=0), "manoeuvre_id 0"),
    (dict(first_sample=1190), "beyond total_samples"),
])
def test_bad_chunks_rejected_with_reason_others_unaffected(kw, match):
    sig = _signal()
    good = chunk_signal(sig, 50, manoeuvre_id=4)
    other = chunk_signal(_signal(seed=1), 50, manoeuvre_id=5)
    asm = ManoeuvreAssembler(timeout_s=1.0)
    out = []
    for c in good[:10] + other[:10]:
        out += asm.add(c, now=0)
    with pytest.raises(ValueError, match=match):
        validate_chunk(_mutate(good[10], **kw))
    with pytest.raises(ValueError, match=match):
        asm.add(_mutate(good[10], **kw), now=0)
    for c in good[10:] + other[10:]:
        out += asm.add(c, now=0)
    assert [o.manoeuvre_id for o in out] == [4, 5]
    assert asm.stats["rejected"] == 1


def test_inconsistent_chunk_of_same_manoeuvre_rejected():
    chunks = chunk_signal(_signal(), 50, manoeuvre_id=6)
    asm = ManoeuvreAssembler()
    asm.add(chunks[0], now=0)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        asm.add(_mutate(chunks[1], sample_rate_hz=1000.0), now=0)
    with pytest.raises(ValueError, match="manoeuvre"):
        asm.add(_mutate(chunks[1], manoeuvre="other@2"), now=0)
    with pytest.raises(ValueError, match="total_samples"):
        asm.add(_mutate(chunks[1], total_samples=1300), now=0)


def test_missing_chunk_dropped_after_timeout_next_still_processed():
    a = chunk_signal(_signal(), 50, manoeuvre_id=10)
    b = chunk_signal(_signal(seed=2), 50, manoeuvre_id=11)
    asm = ManoeuvreAssembler(timeout_s=0.5)
    for c in a[:7] + a[8:]:
        assert asm.add(c, now=0.0) == []
    assert asm.expire(now=0.4) == []
    dropped = asm.expire(now=0.6)
    assert len(dropped) == 1 and isinstance(dropped[0], DroppedManoeuvre)
    d = dropped[0]
    assert d.manoeuvre_id == 10 and "timeout" in d.reason and "50 of 1200" in d.reason
    assert (d.received_samples, d.total_samples) == (1150, 1200)
    # the missing chunk arriving late is ignored, not a new pending manoeuvre
    assert asm.add(a[7], now=0.7) == [] and asm.pending_ids == []
    out = []
    for c in b:
        out += asm.add(c, now=1.0)
    assert [o.manoeuvre_id for o in out] == [11]


def test_interleaved_manoeuvres_and_eviction():
    a = chunk_signal(_signal(), 100, manoeuvre_id=1)
    b = chunk_signal(_signal(seed=1), 100, manoeuvre_id=2)
    asm = ManoeuvreAssembler(max_pending=2)
    out = []
    for ca, cb in zip(a, b, strict=True):
        out += asm.add(ca, now=0) + asm.add(cb, now=0)
    assert [o.manoeuvre_id for o in out] == [1, 2]
    asm.add(chunk_signal(_signal(), 100, manoeuvre_id=3)[0], now=0)
    asm.add(chunk_signal(_signal(), 100, manoeuvre_id=4)[0], now=0)
    out = asm.add(chunk_signal(_signal(), 100, manoeuvre_id=5)[0], now=0)
    assert len(out) == 1 and isinstance(out[0], DroppedManoeuvre) and out[0].manoeuvre_id == 3
    assert "evicted" in out[0].reason


def test_unknown_total_uses_resolver_or_next_manoeuvre():
    sig = _signal(400)
    chunks = [_mutate(c, total_samples=0) for c in chunk_signal(sig, 100, manoeuvre_id=1)]
    asm = ManoeuvreAssembler(resolve_total=lambda key, rate: 400 if key == "default@1" else None)
    out, _ = _assemble(chunks, asm)
    assert len(out) == 1 and out[0].n_samples == 400
    asm = ManoeuvreAssembler()
    out, _ = _assemble(chunks, asm)
    assert out == []
    nxt = _mutate(chunk_signal(sig, 100, manoeuvre_id=2)[0], total_samples=0)
    out = asm.add(nxt, now=0)
    assert len(out) == 1 and out[0].manoeuvre_id == 1 and out[0].n_samples == 400


def test_timeout_must_be_positive():
    with pytest.raises(ValueError):
        ManoeuvreAssembler(timeout_s=0)


def test_lf_result_without_phase_currents_gets_zero_phases():
    sig = _signal(100)
    sig.phase_currents = None
    chunks = chunk_signal(sig, 40)
    assert len(chunks) == 3 and not chunks[0].phase_a.any()
    out, _ = _assemble(chunks)
    assert out[0].phase_currents.shape == (100, 3)
