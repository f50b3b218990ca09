"""Bags of the published contract (docs/contracts.md §4.1: ``StatorCurrents`` without the mfdi
additions ``manoeuvre`` and ``total_samples``), written by ``rosbags`` alone with that original
definition registered here: a manoeuvre is complete when its contiguous samples reach the length
of its profile at the bag's rate (profile from the bag, else ``--manoeuvre``, else the default),
through ``bag info``, ``diagnose --bag`` (stub diagnoser) and the replay converter; and the
committed bench bag ``bags/bench_unit``.
"""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from mfdi_core.bags import bagfile
from mfdi_core.bags import commands as bag_commands
from mfdi_core.bags.stream import catalogue_total, chunk_from_message
from mfdi_core.cli import main as cli_main
from mfdi_core.interfaces import STATOR_CURRENTS, STATOR_CURRENTS_TYPE

REPO = Path(__file__).resolve().parents[2]
BENCH = REPO / "bags" / "bench_unit"
RATE = 2000.0
T0 = 1_700_000_000 * 10**9

#: ``StatorCurrents`` exactly as the published contract defines it (no mfdi additions).
ORIGINAL = """\
std_msgs/Header header
uint32 manoeuvre_id
uint32 first_sample
float64 sample_rate_hz
float32[] phase_a
float32[] phase_b
float32[] phase_c
float32[] equivalent_current
float32[] position_command
float32[] position
"""
ARRAYS = ("phase_a", "phase_b", "phase_c", "equivalent_current", "position_command", "position")


def _original_typestore():
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(ORIGINAL, STATOR_CURRENTS_TYPE))
    return ts


def _write_original(path: Path, manoeuvres: list[tuple[int, int]], *, rate: float = RATE,
                    chunk: int = 100, custom_data: dict[str, str] | None = None,
                    seed: int = 0) -> dict[int, dict[str, np.ndarray]]:
    """A bench logger's bag: ``(manoeuvre_id, samples)`` each, chunks of ``chunk`` samples,
    1.6 s apart, with the ORIGINAL definition; returns the samples written per manoeuvre."""
    ts = _original_typestore()
    msg_t = ts.types[STATOR_CURRENTS_TYPE]
    hdr, tm = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(seed)
    written: dict[int, dict[str, np.ndarray]] = {}
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for key, value in (custom_data or {}).items():
            w.set_custom_data(key, value)
        conn = w.add_connection(STATOR_CURRENTS, STATOR_CURRENTS_TYPE, typestore=ts)
        for i, (mid, n) in enumerate(manoeuvres):
            data = {name: rng.normal(size=n).astype(np.float32) for name in ARRAYS}
            written[mid] = data
            start = T0 + i * 1_600_000_000
            for first in range(0, n, chunk):
                stamp = start + int(round(first * 1e9 / rate))
                sec, nsec = divmod(stamp, 10**9)
                m = msg_t(header=hdr(stamp=tm(sec=sec, nanosec=nsec), frame_id="ema"),
                          manoeuvre_id=mid, first_sample=first, sample_rate_hz=rate,
                          **{k: v[first:first + chunk] for k, v in data.items()})
                w.write(conn, stamp + 50_000_000, ts.serialize_cdr(m, conn.msgtype))
    return written


def _by_id(info):
    return {m["manoeuvre_id"]: m for m in info["manoeuvres"]}


# -- bag info ------------------------------------------------------------------------------

def test_single_manoeuvre_is_complete_at_the_default_length(tmp_path):
    data = _write_original(tmp_path / "one", [(1, 1200)])
    info = bag_commands.bag_info(tmp_path / "one")
    (m,) = info["manoeuvres"]
    assert m["status"] == "complete" and m["manoeuvre"] == "default@1"
    assert m["samples"] == 1200 and m["chunks"] == 12
    found = bag_commands.bag_manoeuvres(tmp_path / "one")
    (man,) = found.complete
    np.testing.assert_array_equal(man.equivalent_current, data[1]["equivalent_current"])
    np.testing.assert_array_equal(man.phase_currents[:, 2], data[1]["phase_c"])
    read = bagfile.read_stator_chunks(tmp_path / "one")
    assert read.contract == "published" and read.profile == "default@1"
    assert read.profile_source == "default manoeuvre"


def test_several_manoeuvres_one_truncated(tmp_path):
    # 6 complete ones, and a truncated one in the middle (the next manoeuvre must not make it
    # "complete" at 700 samples) and one at the end
    mans = [(1, 1200), (2, 1200), (3, 700), (4, 1200), (5, 1200), (6, 1200), (7, 1200),
            (8, 500)]
    _write_original(tmp_path / "six", mans)
    info = bag_commands.bag_info(tmp_path / "six")
    by_id = _by_id(info)
    complete = [i for i, m in by_id.items() if m["status"] == "complete"]
    assert complete == [1, 2, 4, 5, 6, 7]
    assert all(by_id[i]["samples"] == 1200 for i in complete)
    assert by_id[3]["status"] == "bad" and "incomplete" in by_id[3]["reason"]
    assert "700 of 1200 samples" in by_id[3]["reason"]
    assert "500 of 1200 samples" in by_id[8]["reason"]
    assert "total unknown" not in json.dumps(info)


def test_profile_option_and_bag_custom_data(tmp_path, capsys):
    _write_original(tmp_path / "b", [(1, 1200), (2, 1200)])
    # --manoeuvre NAME: its key and its length (chirp@1 is 1.0 s = 2000 samples)
    step = bag_commands.bag_info(tmp_path / "b", manoeuvre="step")
    assert {m["manoeuvre"] for m in step["manoeuvres"]} == {"step@1"}
    assert {m["status"] for m in step["manoeuvres"]} == {"complete"}
    chirp = bag_commands.bag_info(tmp_path / "b", manoeuvre="chirp")
    assert all("1200 of 2000 samples" in m["reason"] for m in chirp["manoeuvres"])
    # the command line, and an unknown name refused by argparse with the known ones
    assert cli_main(["bag", "info", str(tmp_path / "b"), "--json", "--manoeuvre", "step"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {m["manoeuvre"] for m in doc["manoeuvres"]} == {"step@1"}
    with pytest.raises(SystemExit) as exc:
        cli_main(["bag", "info", str(tmp_path / "b"), "--manoeuvre", "bogus"])
    assert exc.value.code == 2 and "unknown manoeuvre 'bogus'" in capsys.readouterr().err
    # the bag says (custom_data mfdi.manoeuvre): that wins over --manoeuvre
    _write_original(tmp_path / "says", [(1, 2000)], custom_data={"mfdi.manoeuvre": "chirp@1"})
    info = bag_commands.bag_info(tmp_path / "says", manoeuvre="step")
    (m,) = info["manoeuvres"]
    assert (m["manoeuvre"], m["status"], m["samples"]) == ("chirp@1", "complete", 2000)
    read = bagfile.read_stator_chunks(tmp_path / "says", manoeuvre="step")
    assert read.profile_source == "bag custom_data mfdi.manoeuvre"


def test_length_is_resolved_at_the_bags_rate(tmp_path):
    # the profile's duration (0.6 s) at the bag's 4 kHz: 2400 samples
    assert catalogue_total("default@1", 4000.0) == 2400
    assert catalogue_total("default@1", 2000.0) == 1200
    assert catalogue_total("default@1", 1234.5) is None  # not a whole number of samples
    _write_original(tmp_path / "fast", [(1, 2400), (2, 1200)], rate=4000.0)
    by_id = _by_id(bag_commands.bag_info(tmp_path / "fast"))
    assert by_id[1]["status"] == "complete" and by_id[1]["samples"] == 2400
    assert "1200 of 2400 samples" in by_id[2]["reason"]


# -- diagnose --bag (stub diagnoser: plumbing only) ----------------------------------------

class StubDiagnoser:
    """Records the values it gets; no real diagnosis."""

    made: list[StubDiagnoser] = []

    def __init__(self, encoding_map, **kwargs):
        self.kwargs = kwargs
        self.calls: list[np.ndarray] = []
        StubDiagnoser.made.append(self)

    def diagnose(self, values, local_values=None):
        self.calls.append(np.asarray(values))
        return SimpleNamespace(to_dict=lambda: {
            "names": ["friction"], "k": [0.0], "discrepancy": 0.5, "method": "NM-MFEI",
            "evaluations": [3, 1], "model_cost_s": 0.0, "elapsed_s": 0.01, "converged": True})


def test_diagnose_bag_of_the_published_contract(tmp_path):
    data = _write_original(tmp_path / "d", [(1, 1200), (2, 1200), (3, 800)])
    StubDiagnoser.made.clear()
    diag = bag_commands.diagnose_bag(tmp_path / "d", diagnoser_factory=StubDiagnoser,
                                     local="none")
    assert [r["manoeuvre_id"] for r in diag.results] == [1, 2]
    assert all(r["manoeuvre"] == "default@1" and r["samples"] == 1200 for r in diag.results)
    (bad,) = diag.rejected
    assert bad.manoeuvre_id == 3 and "800 of 1200 samples" in bad.reason
    (stub,) = StubDiagnoser.made
    from mfdi_core.compression import load_default_map

    want = load_default_map().transform(data[1]["equivalent_current"].astype(float),
                                        manoeuvre="default@1", sample_rate_hz=RATE)
    np.testing.assert_allclose(stub.calls[0], want)
    # a foreign profile named on the command line: complete at its length, refused by the map
    _write_original(tmp_path / "step", [(1, 1200)])
    diag = bag_commands.diagnose_bag(tmp_path / "step", diagnoser_factory=StubDiagnoser,
                                     local="none", manoeuvre="step@1")
    (bad,) = diag.rejected
    assert not diag.results and "encoding map refused" in bad.reason and "step@1" in bad.reason


def test_diagnose_cli_exit_codes_and_manoeuvre_option(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bag_commands, "make_diagnoser", StubDiagnoser)
    _write_original(tmp_path / "ok", [(1, 1200), (2, 1200)])
    code = cli_main(["diagnose", "--bag", str(tmp_path / "ok"), "--json", "--local", "none"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and [r["manoeuvre_id"] for r in doc["results"]] == [1, 2]
    assert doc["rejected"] == []
    code = cli_main(["diagnose", "--bag", str(tmp_path / "ok"), "--json", "--local", "none",
                     "--manoeuvre", "chirp"])
    out, err = capsys.readouterr()
    assert code == 2 and "1200 of 2000 samples" in err


# -- replay conversion (core part; the live replay: tests/ros/test_bench_replay.py) --------

def test_converter_gives_the_installed_type_with_the_profile_filled(tmp_path):
    data = _write_original(tmp_path / "c", [(4, 1200)])
    installed = bagfile.typestore()
    with bagfile.BagReader(tmp_path / "c") as bag:
        assert bagfile.StatorConverter.missing_fields(bag, STATOR_CURRENTS_TYPE) == []
        convert = bagfile.StatorConverter(bag, installed, bagfile.bag_profile(bag)[0])
        msgs = [installed.deserialize_cdr(convert(conn, raw), STATOR_CURRENTS_TYPE)
                for conn, _, raw in bag.raw_messages([STATOR_CURRENTS])]
    assert len(msgs) == 12
    assert {(m.manoeuvre, m.total_samples, m.manoeuvre_id) for m in msgs} == {
        ("default@1", 1200, 4)}
    assert msgs[0].header.frame_id == "ema" and msgs[1].header.stamp.nanosec == 50_000_000
    got = np.concatenate([np.asarray(m.position) for m in msgs])
    np.testing.assert_array_equal(got, data[4]["position"])
    assert chunk_from_message(msgs[5]).first_sample == 500


# -- the committed bench bag ---------------------------------------------------------------

def test_bench_unit_bag_info_reports_six_complete_manoeuvres(capsys):
    assert cli_main(["bag", "info", str(BENCH), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    mans = doc["manoeuvres"]
    assert [m["manoeuvre_id"] for m in mans] == [1, 2, 3, 4, 5, 6]
    assert all(m["status"] == "complete" and m["manoeuvre"] == "default@1"
               and m["samples"] == 1200 for m in mans)
    assert doc["custom_data"] == {} and doc["ros_distro"] == "rosbags"
    with bagfile.BagReader(BENCH) as bag:  # still the published contract: nothing converted
        assert "total_samples" not in bag.field_names(STATOR_CURRENTS_TYPE)
