"""``compression`` node: reassembles manoeuvres from ``StatorCurrents`` and applies the map.

Chunks are reassembled by :class:`mfdi_core.bags.stream.ManoeuvreAssembler` (ordered by
``first_sample``, duplicates ignored, malformed chunks rejected with the reason); a complete
manoeuvre goes through the ``EncodingMap`` (which refuses a manoeuvre, sample rate or length it
was not built for) and is published as one ``CompressedSignal``; with a calibrated unit
(``unit_path``) its healthy baseline is subtracted first (:mod:`mfdi_core.fdi.baseline`). A
manoeuvre whose chunks stop coming is dropped after ``chunk_timeout_s``. Every rejection or drop
is logged and turns the node's ``/diagnostics`` status WARN for ``warn_hold_s``; good data around
it is still processed.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node

from mfdi_core.bags.stream import chunk_from_message
from mfdi_ros import diagnostics as diag
from mfdi_ros.node_common import Params, as_array, run_node
from mfdi_ros.topics import COMPRESSED, COMPRESSED_QOS, STATOR_CURRENTS, STATOR_CURRENTS_QOS

NODE_NAME = "mfdi_compression"


def load_map(path: str) -> Any:
    """The encoding map at ``path``, or the packaged default map for ``""``."""
    from mfdi_core.compression import EncodingMap, load_default_map

    return EncodingMap.load(path) if path else load_default_map()


def load_unit_map(map_path: str, unit_path: str) -> tuple[Any, Any, float | None]:
    """(encoding map, the unit's healthy baseline or None, its calibrated sensor noise or None)
    of a node's ``map_path`` and ``unit_path``: without a unit, :func:`load_map`; with one
    (``mfdi calibrate``'s YAML), its map unless ``map_path``, the parameter check of
    :func:`mfdi_core.fdi.calibration.load_unit` and its baseline when the calibration found it
    significant."""
    if not unit_path:
        return load_map(map_path), None, None
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(unit_path, map_path or None)
    return unit.encoding_map, unit.baseline, unit.sensor_sd


class CompressionNode(Node):
    """``StatorCurrents`` chunks in, one ``CompressedSignal`` per manoeuvre out."""

    def __init__(self, encoding_map: Any = None, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        from mfdi_msgs.msg import CompressedSignal, StatorCurrents

        from mfdi_core.bags.stream import ManoeuvreAssembler, catalogue_total

        p = self.params = Params(self)
        p.declare("map_path", "", "encoding map file ('' = the packaged default map)",
                  read_only=True)
        p.declare("unit_path", "", "the unit's parameter YAML (mfdi calibrate): its map "
                  "<stem>.map.json unless map_path, and its healthy baseline, subtracted from "
                  "every manoeuvre before the map ('' = none; set the same on the diagnosis "
                  "node)", read_only=True)
        p.declare("chunk_timeout_s", 2.0, "drop a manoeuvre when no chunk came for this long",
                  float_range=(0.01, 3600.0), on_change=self._set_timeout)
        p.declare("max_pending", 8, "manoeuvres assembled at once (oldest dropped beyond)",
                  int_range=(1, 1000), read_only=True)
        p.declare("warn_hold_s", 10.0, "keep the status WARN this long after a rejection/drop",
                  float_range=(0.0, 86400.0))
        self.map, self.baseline, _ = load_unit_map(p.value("map_path"), p.value("unit_path"))\
            if encoding_map is None else (encoding_map, None, None)
        self.assembler = ManoeuvreAssembler(
            timeout_s=p.value("chunk_timeout_s"), resolve_total=catalogue_total,
            max_pending=p.value("max_pending"))
        self._out_type = CompressedSignal
        self.published = 0
        self.rejected_manoeuvres = 0
        self.last_problem = ""
        self._problem_t = -1e18
        self.last_published: dict[str, Any] = {}
        self._pub = self.create_publisher(CompressedSignal, COMPRESSED, COMPRESSED_QOS)
        self._sub = self.create_subscription(StatorCurrents, STATOR_CURRENTS, self._on_chunk,
                                             STATOR_CURRENTS_QOS)
        self._timer_group = MutuallyExclusiveCallbackGroup()
        self.create_timer(0.1, self._expire, self._timer_group)
        self.updater = diag.Updater(self, hardware_id="mfdi", callback_group=self._timer_group)
        self.updater.add("compression", self._diag)
        CompressedSignal()  # warm up
        self.get_logger().info(f"ready: map {self.map.map_id} ({self.map.manoeuvre} at "
                               f"{self.map.sample_rate_hz:g} Hz, {len(self.map.sample_indices)} "
                               "informative samples)" + ("" if self.baseline is None else
                               f"; unit {p.value('unit_path')}: healthy baseline "
                               f"{self.baseline.summary()}"))

    def _set_timeout(self, value: float) -> None:
        self.assembler.timeout_s = float(value)

    def _problem(self, text: str) -> None:
        self.last_problem = text
        self._problem_t = time.monotonic()
        self.get_logger().warning(text)
        self.updater.force_update()

    def _on_chunk(self, msg: Any) -> None:
        chunk = chunk_from_message(msg)
        try:
            results = self.assembler.add(chunk)
        except ValueError as exc:
            self._problem(f"rejected StatorCurrents (manoeuvre {msg.manoeuvre_id}, "
                          f"first_sample {msg.first_sample}): {exc}")
            return
        self._handle(results)

    def _expire(self) -> None:
        self._handle(self.assembler.expire())

    def _handle(self, results: list) -> None:
        from mfdi_core.bags.stream import DroppedManoeuvre

        for r in results:
            if isinstance(r, DroppedManoeuvre):
                self._problem(f"dropped manoeuvre {r.manoeuvre_id}: {r.reason}")
                continue
            try:
                if self.baseline is not None:
                    r = self.baseline.correct(r)
                values = np.asarray(self.map.transform(r.equivalent_current,
                                                       manoeuvre=r.manoeuvre,
                                                       sample_rate_hz=r.sample_rate_hz),
                                    dtype=np.float64)
            except ValueError as exc:
                self.rejected_manoeuvres += 1
                self._problem(f"rejected manoeuvre {r.manoeuvre_id}: {exc}")
                continue
            out = self._out_type()
            out.header.stamp.sec, out.header.stamp.nanosec = divmod(int(r.stamp_ns), 10**9)
            out.manoeuvre_id = int(r.manoeuvre_id)
            out.map_id = str(self.map.map_id)
            out.sample_indices = as_array("I", self.map.sample_indices)
            out.values = as_array("d", values)
            self._pub.publish(out)
            self.published += 1
            self.last_published = {"manoeuvre_id": r.manoeuvre_id, "samples": r.n_samples,
                                   "chunks": r.n_chunks, "duplicates": r.duplicates}
            self.get_logger().info(f"manoeuvre {r.manoeuvre_id} compressed: {r.n_samples} "
                                   f"samples from {r.n_chunks} chunks -> {values.size} values")

    def _diag(self, st: diag.Status) -> None:
        recent = time.monotonic() - self._problem_t <= float(self.params.value("warn_hold_s"))
        if recent and self.last_problem:
            st.summary(diag.WARN, self.last_problem)
        else:
            st.summary(diag.OK, f"map {self.map.map_id} loaded; {self.published} manoeuvres "
                       "compressed")
        st.add("map_id", self.map.map_id)
        st.add("healthy_baseline", "none" if self.baseline is None else
               f"{self.baseline.manoeuvres} manoeuvres, {self.baseline.manoeuvre}")
        st.add("published", self.published)
        for key, val in self.assembler.stats.items():
            st.add(f"chunks_{key}" if key in ("duplicates", "rejected", "late") else key, val)
        st.add("rejected_manoeuvres", self.rejected_manoeuvres)
        st.add("pending", self.assembler.pending_ids)
        st.add("last_problem", self.last_problem)


def main(args: list[str] | None = None) -> int:
    return run_node(CompressionNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
