"""Bag I/O without ROS: interop with the independent rosbags and mcap libraries, the rosbag2 v9
layout (docs/platform.md §5.1), and bad input (one clear error line, nothing left behind).
"""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from mfdi_core.bags import bagfile, rosbag
from mfdi_core.bags.info import bag_info
from mfdi_core.bags.manoeuvres import bag_manoeuvres
from mfdi_core.bags.stream import chunk_signal
from mfdi_core.cli import main as cli_main

REPO = Path(__file__).resolve().parents[2]
MSG_DIR = REPO / "msg_defs" / "msg"
RATE = 2000.0
N = 1200
T0 = 1_735_689_600 * 10**9


def _signal(seed: int = 0, n: int = N) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    return SimpleNamespace(current=rng.normal(size=n), phase_currents=rng.normal(size=(n, 3)),
                           position_command=np.sin(t), position=np.cos(t), t=t)


def _chunks(mid: int = 1, seed: int = 0, start_ns: int = T0):
    return chunk_signal(_signal(seed), 50, manoeuvre_id=mid, sample_rate_hz=RATE,
                        manoeuvre="default@1", start_ns=start_ns)


def _independent_typestore():
    """Type store built the way any rosbags user would, straight from msg_defs/."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    for f in MSG_DIR.glob("*.msg"):
        ts.register(get_types_from_msg(f.read_text(), f"mfdi_msgs/msg/{f.stem}"))
    return ts


def _rosbags_write(path: Path, chunks, *, topic="/ema/stator_currents", ts=None) -> None:
    """Write a bag with rosbags alone (docs/platform.md §5.2), not with mfdi."""
    ts = ts or _independent_typestore()
    z = QosTime(sec=0, nsec=0)
    qos = Qos(history=QosHistory.KEEP_LAST, depth=256, reliability=QosReliability.RELIABLE,
              durability=QosDurability.VOLATILE, deadline=z, lifespan=z,
              liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=z,
              avoid_ros_namespace_conventions=False)
    msg_t = ts.types["mfdi_msgs/msg/StatorCurrents"]
    header_t, time_t = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, "mfdi_msgs/msg/StatorCurrents", typestore=ts,
                                offered_qos_profiles=[qos])
        for c in chunks:
            sec, nsec = divmod(c.stamp_ns, 10**9)
            msg = msg_t(header=header_t(stamp=time_t(sec=sec, nanosec=nsec), frame_id="bench"),
                        manoeuvre_id=c.manoeuvre_id, first_sample=c.first_sample,
                        sample_rate_hz=c.sample_rate_hz, manoeuvre=c.manoeuvre,
                        total_samples=c.total_samples,
                        **{k: np.asarray(v, np.float32) for k, v in c.arrays().items()})
            w.write(conn, c.stamp_ns, ts.serialize_cdr(msg, conn.msgtype))


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli_main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# -- interop -------------------------------------------------------------------------------


def test_mfdi_bag_opens_in_rosbags_with_same_values(tmp_path):
    chunks = _chunks(mid=3)
    bagfile.write_chunks(tmp_path / "b", chunks)
    ts = get_typestore(Stores.ROS2_JAZZY)  # no mfdi types: register from the bag itself
    with Reader(tmp_path / "b") as r:
        for c in r.connections:
            if c.msgtype not in ts.types:
                ts.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        got = [(t, ts.deserialize_cdr(raw, conn.msgtype)) for conn, t, raw in r.messages()]
        assert r.message_count == len(chunks)
        (conn,) = r.connections
        assert conn.topic == "/ema/stator_currents"
        assert conn.msgtype == "mfdi_msgs/msg/StatorCurrents"
        assert conn.digest == _independent_typestore().hash_rihs01(conn.msgtype)
        (q,) = conn.ext.offered_qos_profiles
        assert q.reliability == QosReliability.RELIABLE and q.depth == 256
    assert len(got) == len(chunks)
    for (t, msg), c in zip(got, chunks, strict=True):
        assert t == c.stamp_ns
        assert (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) == c.stamp_ns
        assert (msg.manoeuvre_id, msg.first_sample, msg.total_samples) == (3, c.first_sample, N)
        assert msg.sample_rate_hz == RATE and msg.manoeuvre == "default@1"
        for name, arr in c.arrays().items():
            np.testing.assert_array_equal(getattr(msg, name), np.asarray(arr, np.float32))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_mfdi_bag_reads_with_mcap_ros2(tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    chunks = _chunks()
    bagfile.write_chunks(tmp_path / "b", chunks)
    items = list(read_ros2_messages(str(tmp_path / "b" / "b.mcap")))
    assert len(items) == len(chunks)
    assert items[5].schema.name == "mfdi_msgs/msg/StatorCurrents"
    np.testing.assert_allclose(items[5].ros_msg.phase_b, chunks[5].phase_b, rtol=1e-6)


def test_rosbags_written_bag_is_read_by_mfdi(tmp_path):
    chunks = _chunks(mid=9, seed=4)
    _rosbags_write(tmp_path / "ext", chunks)
    read = bagfile.read_stator_chunks(tmp_path / "ext")
    assert read.problems == [] and len(read.chunks) == len(chunks)
    found = bag_manoeuvres(tmp_path / "ext")
    (man,) = found.complete
    assert found.bad == [] and man.manoeuvre_id == 9 and man.n_samples == N
    np.testing.assert_allclose(man.equivalent_current,
                               np.asarray(_signal(4).current, np.float32))
    info = bag_info(tmp_path / "ext")
    assert info["message_count"] == len(chunks)
    assert info["manoeuvres"][0]["status"] == "complete"


def test_bare_mcap_without_metadata_is_read(tmp_path):
    _rosbags_write(tmp_path / "ext", _chunks())
    bare = tmp_path / "bare.mcap"
    shutil.copy(tmp_path / "ext" / "ext.mcap", bare)
    assert len(bagfile.read_stator_chunks(bare).chunks) == N // 50
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(bare, lone / "x.mcap")  # a directory with one .mcap and no metadata.yaml
    assert len(bagfile.read_stator_chunks(lone).chunks) == N // 50


def test_older_interface_without_mfdi_additions_is_read(tmp_path):
    """A producer using the published definition (no manoeuvre/total_samples fields)."""
    text = "\n".join(line for line in (MSG_DIR / "StatorCurrents.msg").read_text().splitlines()
                     if not line.startswith(("string manoeuvre", "uint32 total_samples")))
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(text, "mfdi_msgs/msg/StatorCurrents"))
    msg_t = ts.types["mfdi_msgs/msg/StatorCurrents"]
    h, tm = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    with Writer(tmp_path / "old", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/ema/stator_currents", msg_t.__msgtype__, typestore=ts)
        for c in _chunks():
            m = msg_t(header=h(stamp=tm(sec=1, nanosec=c.first_sample), frame_id=""),
                      manoeuvre_id=1, first_sample=c.first_sample, sample_rate_hz=RATE,
                      **{k: np.asarray(v, np.float32) for k, v in c.arrays().items()})
            w.write(conn, 10**9 + c.first_sample, ts.serialize_cdr(m, conn.msgtype))
    read = bagfile.read_stator_chunks(tmp_path / "old")
    assert len(read.chunks) == N // 50
    # the published contract names no manoeuvre: the default profile is filled in, the length
    # stays unknown in the chunk (the assembler resolves it from the profile at the bag's rate)
    assert read.chunks[0].manoeuvre == "default@1" and read.chunks[0].total_samples == 0
    assert read.contract == "published" and read.profile_source == "default manoeuvre"


# -- the rosbag2 v9 layout (docs/platform.md §5.1) -------------------------------------------------

QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan",
            "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"}


def test_metadata_yaml_matches_documented_v9_schema(tmp_path):
    chunks = _chunks()
    bagfile.write_chunks(tmp_path / "run", chunks, custom_data={"mfdi.run": "t1"})
    doc = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())
    assert set(doc) == {"rosbag2_bagfile_information"}
    info = doc["rosbag2_bagfile_information"]
    required = {"version", "storage_identifier", "relative_file_paths", "files", "duration",
                "starting_time", "message_count", "compression_format", "compression_mode",
                "custom_data", "ros_distro", "topics_with_message_count"}
    assert required <= set(info)
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["message_count"] == len(chunks)
    assert info["custom_data"] == {"mfdi.run": "t1"}
    (rel,) = info["relative_file_paths"]
    assert (tmp_path / "run" / rel).is_file() and rel.endswith(".mcap")
    (f,) = info["files"]
    assert f["path"] == rel and f["message_count"] == len(chunks)
    start = chunks[0].stamp_ns
    span = chunks[-1].stamp_ns - start
    assert f["starting_time"] == {"nanoseconds_since_epoch": start}
    assert info["starting_time"] == {"nanoseconds_since_epoch": start}
    assert f["duration"] == info["duration"] == {"nanoseconds": span}
    (topic,) = info["topics_with_message_count"]
    assert topic["message_count"] == len(chunks)
    meta = topic["topic_metadata"]
    assert meta["name"] == "/ema/stator_currents"
    assert meta["type"] == "mfdi_msgs/msg/StatorCurrents"
    assert meta["serialization_format"] == "cdr"
    assert meta["type_description_hash"].startswith("RIHS01_")
    qos_list = meta["offered_qos_profiles"]
    assert isinstance(qos_list, list) and len(qos_list) == 1  # v9: a list, not a string
    q = qos_list[0]
    assert set(q) == QOS_KEYS
    assert (q["history"], q["depth"], q["reliability"], q["durability"]) == (
        "keep_last", 256, "reliable", "volatile")
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        assert set(q[key]) == {"sec", "nsec"}


def test_mcap_file_follows_ros2_profile(tmp_path):
    bagfile.write_chunks(tmp_path / "run", _chunks())
    with open(tmp_path / "run" / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        msgs = list(reader.iter_messages())
        metadata = list(reader.iter_metadata())
    assert header.profile == "ros2"
    (schema,) = summary.schemas.values()
    assert schema.name == "mfdi_msgs/msg/StatorCurrents" and schema.encoding == "ros2msg"
    text = schema.data.decode()
    assert text.startswith("std_msgs/Header header\n")
    assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in text
    assert "\nMSG: builtin_interfaces/Time\n" in text
    (channel,) = summary.channels.values()
    assert channel.message_encoding == "cdr" and channel.topic == "/ema/stator_currents"
    qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
    assert isinstance(qos, list) and set(qos[0]) == QOS_KEYS
    assert summary.statistics is not None and summary.statistics.message_count == N // 50
    assert [m.name for m in metadata] == ["rosbag2"]
    assert "serialized_metadata" in metadata[0].metadata
    assert len(msgs) == N // 50


def test_writer_is_atomic(tmp_path):
    out = tmp_path / "bag"
    with pytest.raises(RuntimeError), rosbag.BagWriter(out) as w:
        w.add_topic("/ema/stator_currents", bagfile.STATOR_CURRENTS_TYPE)
        w.write_raw("/ema/stator_currents", 1, b"\0\1\0\0")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    bagfile.write_chunks(out, _chunks())
    with pytest.raises(rosbag.BagError, match="already exists"):
        bagfile.write_chunks(out, _chunks())


# -- bad input -------------------------------------------------------------------------------


def _one_error_line(err: str, *needles: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_missing_directory(tmp_path, capsys):
    missing = tmp_path / "nope"
    code, out, err = _cli(capsys, "diagnose", "--bag", str(missing))
    assert code != 0 and out == ""
    _one_error_line(err, str(missing), "not found")
    code, _, err = _cli(capsys, "bag", "info", str(missing))
    assert code != 0
    _one_error_line(err, str(missing), "not found")


@pytest.mark.parametrize("how", ["truncated", "empty", "garbage_tail"])
def test_truncated_or_corrupt_mcap(tmp_path, capsys, how):
    bagfile.write_chunks(tmp_path / "b", _chunks())
    f = tmp_path / "b" / "b.mcap"
    data = f.read_bytes()
    f.write_bytes({"truncated": data[: len(data) // 2], "empty": b"",
                   "garbage_tail": data[:-40] + b"x" * 40}[how])
    for argv in (("bag", "info", str(tmp_path / "b")), ("diagnose", "--bag", str(tmp_path / "b"))):
        code, out, err = _cli(capsys, *argv)
        assert code != 0 and out == ""
        _one_error_line(err, str(f))


def test_corrupt_message_payload_is_reported_per_message(tmp_path):
    """Bytes flipped inside one message: that message is reported, the others still read."""
    chunks = _chunks()
    bagfile.write_chunks(tmp_path / "b", chunks)
    f = tmp_path / "b" / "b.mcap"
    data = bytearray(f.read_bytes())
    marker = np.asarray(chunks[4].phase_a, np.float32).tobytes()[:16]
    at = data.find(marker)
    assert at > 0
    # the uint32 length prefix of phase_a sits just before its data: make it absurd
    data[at - 4:at] = (10**8).to_bytes(4, "little")
    f.write_bytes(bytes(data))
    read = bagfile.read_stator_chunks(tmp_path / "b")
    assert len(read.chunks) == len(chunks) - 1
    assert len(read.problems) == 1 and "message 4" in read.problems[0]
    found = bag_manoeuvres(tmp_path / "b")
    assert found.complete == [] and "incomplete" in found.bad[0].reason


def test_bag_without_stator_currents(tmp_path, capsys):
    ts = get_typestore(Stores.ROS2_JAZZY)
    with rosbag.BagWriter(tmp_path / "other", ts=ts) as w:
        w.add_topic("/chatter", "std_msgs/msg/String")
        w.write("/chatter", 5, ts.types["std_msgs/msg/String"](data="hi"))
    code, out, err = _cli(capsys, "diagnose", "--bag", str(tmp_path / "other"))
    assert code != 0 and out == ""
    _one_error_line(err, str(tmp_path / "other"), "no /ema/stator_currents", "/chatter")
    code, out, _ = _cli(capsys, "bag", "info", str(tmp_path / "other"))
    assert code == 0 and "/chatter" in out and "no /ema/stator_currents" in out


def test_wrong_type_on_stator_topic(tmp_path, capsys):
    ts = get_typestore(Stores.ROS2_JAZZY)
    with rosbag.BagWriter(tmp_path / "wrong", ts=ts) as w:
        w.add_topic("/ema/stator_currents", "std_msgs/msg/String")
        w.write("/ema/stator_currents", 5, ts.types["std_msgs/msg/String"](data="hi"))
    code, _, err = _cli(capsys, "diagnose", "--bag", str(tmp_path / "wrong"))
    assert code != 0
    _one_error_line(err, "std_msgs/msg/String", "expected mfdi_msgs/msg/StatorCurrents")


def test_unknown_message_type(tmp_path, capsys):
    """A foreign type on the stator topic; then one with no definition in the bag or installed."""
    msgdef = "int32 x\n"
    with rosbag.BagWriter(tmp_path / "unk") as w:
        w.add_topic("/ema/stator_currents", "acme_msgs/msg/Currents", msgdef=msgdef,
                    rihs01="RIHS01_" + "0" * 64)
        w.write_raw("/ema/stator_currents", 5, b"\0\1\0\0\7\0\0\0")
    code, _, err = _cli(capsys, "diagnose", "--bag", str(tmp_path / "unk"))
    assert code != 0
    _one_error_line(err, "acme_msgs/msg/Currents")
    bare = tmp_path / "bare"
    bare.mkdir()
    _write_mcap_without_schema(bare / "x.mcap")
    code, _, err = _cli(capsys, "diagnose", "--bag", str(bare))
    assert code != 0
    _one_error_line(err, "acme_msgs/msg/Currents", "unknown message type")


def _write_mcap_without_schema(path: Path) -> None:
    """A ros2-profile MCAP whose schema carries no definition text."""
    from mcap.writer import Writer as McapWriter

    with open(path, "wb") as fh:
        w = McapWriter(fh)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(name="acme_msgs/msg/Currents", encoding="ros2msg", data=b"")
        cid = w.register_channel(topic="/ema/stator_currents", message_encoding="cdr",
                                 schema_id=sid, metadata={"offered_qos_profiles": ""})
        w.add_message(channel_id=cid, log_time=5, publish_time=5, data=b"\0\1\0\0\7\0\0\0")
        w.finish()


def test_bad_manoeuvres_are_listed_good_ones_kept(tmp_path):
    good = _chunks(mid=1)
    incomplete = _chunks(mid=2, seed=1, start_ns=T0 + 10**9)[:-3]
    nan = _chunks(mid=3, seed=2, start_ns=T0 + 2 * 10**9)
    nan[5].phase_b[3] = np.nan
    foreign = chunk_signal(_signal(3), 50, manoeuvre_id=4, sample_rate_hz=RATE,
                           manoeuvre="nosuch@9", start_ns=T0 + 3 * 10**9)
    bagfile.write_chunks(tmp_path / "mixed", good + incomplete + nan + foreign)
    found = bag_manoeuvres(tmp_path / "mixed")
    assert sorted(m.manoeuvre_id for m in found.complete) == [1, 4]
    bad = {b.manoeuvre_id: b.reason for b in found.bad}
    assert set(bad) == {2, 3}
    assert "incomplete" in bad[2] and f"{N - 150} of {N}" in bad[2]
    assert "non-finite" in bad[3]
    info = bag_info(tmp_path / "mixed")
    assert [m["status"] for m in info["manoeuvres"]] == ["complete", "bad", "bad", "complete"]


def test_read_manoeuvres_gives_the_map_values_and_names_the_refusals(tmp_path):
    """Through the intake: the good manoeuvre with its map values, the one the map refuses
    listed with the reason, and a corrupt re-send of a completed one as a problem."""
    from mfdi_core.bags.manoeuvres import read_manoeuvres
    from mfdi_core.compression import load_default_map

    good = _chunks(mid=1)
    resend = dataclasses.replace(good[2], phase_a=np.full(len(good[2]), np.inf))
    foreign = chunk_signal(_signal(3), 50, manoeuvre_id=4, sample_rate_hz=RATE,
                           manoeuvre="nosuch@9", start_ns=T0 + 3 * 10**9)
    bagfile.write_chunks(tmp_path / "b", good + [resend] + foreign)
    emap = load_default_map()
    found = read_manoeuvres(tmp_path / "b", {"map": emap})
    (ready,) = found.ready
    assert ready.manoeuvre_id == 1
    np.testing.assert_allclose(ready.values["map"], emap.transform(
        np.asarray(_signal(0).current, np.float32).astype(float)))
    (bad,) = found.bad
    assert (bad.manoeuvre_id, bad.step) == (4, "map")
    assert bad.reason.startswith("encoding map refused it: ") and "nosuch@9" in bad.reason
    assert found.completed_ids() == {1, 4}
    (problem,) = found.problems
    assert problem.startswith("manoeuvre 1: chunk at sample 100 rejected") and "phase_a" in problem
