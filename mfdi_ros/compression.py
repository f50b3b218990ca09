"""``compression`` node: reassembles manoeuvres from ``StatorCurrents`` and applies the map.

Chunks go through the manoeuvre intake (:class:`mfdi_core.bags.intake.ManoeuvreIntake`: ordered by
``first_sample``, duplicates ignored, malformed chunks rejected with the reason); with a calibrated
unit (``unit_path``) and ``subtract_baseline`` its healthy baseline is subtracted from a complete
manoeuvre (:mod:`mfdi_core.fdi.baseline`; by default it is not: the policy of ``mfdi diagnose``,
whose ``--subtract-baseline`` the parameter mirrors, docs/bench.md §4), then the
``EncodingMap`` (which refuses a manoeuvre, sample rate or length it was not built for) gives
its values, published as one ``CompressedSignal``. A manoeuvre whose chunks stop coming is
dropped after ``chunk_timeout_s``. Each ``CompressedSignal``
states the unit it was corrected for (``parameter_hash``: of the unit's parameters, the nominal set
without one). Every rejection or drop is logged and turns the node's ``/diagnostics`` status WARN
for ``warn_hold_s``; good data around it is still processed.
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup

from mfdi_core.bags.intake import CHUNK, DROPPED, ManoeuvreIntake, Rejection
from mfdi_ros import diagnostics as diag
from mfdi_ros.managed_node import ManagedNode
from mfdi_ros.node_common import as_array, run_node
from mfdi_ros.node_maps import NodeUnit, load_node_unit, unit_parameters
from mfdi_ros.topics import COMPRESSED, COMPRESSED_QOS, STATOR_CURRENTS, STATOR_CURRENTS_QOS

NODE_NAME = "mfdi_compression"


class CompressionNode(ManagedNode):
    """``StatorCurrents`` chunks in, one ``CompressedSignal`` per manoeuvre out (managed node:
    :mod:`mfdi_ros.managed_node`). ``configure`` loads map and unit; ``activate`` subscribes
    to the chunks and starts the time-out timer; ``deactivate`` unsubscribes and drops the
    manoeuvres still being assembled (counted in ``dropped_on_deactivate``)."""

    def __init__(self, encoding_map: Any = None, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), hardware_id="mfdi", **kwargs)
        from mfdi_msgs.msg import CompressedSignal, StatorCurrents

        p = self.params
        p.declare("map_path", "", "encoding map file ('' = the packaged default map)",
                  read_only=True)
        p.declare("unit_path", "", "the unit's parameter YAML (mfdi calibrate): its map "
                  "<stem>.map.json unless map_path, and its healthy baseline (subtracted before "
                  "the map with subtract_baseline) ('' = none; set the same on every node)",
                  read_only=True)
        p.declare("subtract_baseline", False, "subtract the unit's healthy baseline (k = 0) "
                  "from every manoeuvre before the map, as mfdi diagnose --subtract-baseline "
                  "(default false: not subtracted, the diagnosis adds the unit's model "
                  "discrepancy to its noise instead; set the same on the diagnosis node)",
                  read_only=True)
        p.declare("chunk_timeout_s", 2.0, "drop a manoeuvre when no chunk came for this long",
                  float_range=(0.01, 3600.0), on_change=self._set_timeout)
        p.declare("max_pending", 8, "manoeuvres assembled at once (oldest dropped beyond)",
                  int_range=(1, 1000), read_only=True)
        p.declare("warn_hold_s", 10.0, "keep the status WARN this long after a rejection/drop",
                  float_range=(0.0, 86400.0))
        self._given_map = encoding_map
        self._out_type, self._in_type = CompressedSignal, StatorCurrents
        self.map: Any = None
        self.baseline: Any = None
        self.parameter_hash = ""
        self.intake: Any = None
        self.published = 0
        self.rejected_manoeuvres = 0
        self.dropped_on_deactivate = 0
        self.last_problem = ""
        self._problem_t = -1e18
        self.last_published: dict[str, Any] = {}
        self._timer_group = MutuallyExclusiveCallbackGroup()

    def configure(self) -> None:
        p = self.params
        _, self.parameter_hash = unit_parameters(str(p.value("unit_path")))
        unit = load_node_unit(p.value("map_path"), p.value("unit_path"),
                              bool(p.value("subtract_baseline"))) \
            if self._given_map is None else NodeUnit(self._given_map)
        self.map, self.baseline = unit.map, unit.baseline
        self.intake = ManoeuvreIntake({"map": self.map}, baseline=self.baseline,
                                      timeout_s=p.value("chunk_timeout_s"),
                                      max_pending=p.value("max_pending"))
        self._pub = self.configured_publisher(self._out_type, COMPRESSED, COMPRESSED_QOS)
        self.updater.add("compression", self._diag)
        self._out_type()  # warm up
        self.get_logger().info(f"configured: map {self.map.map_id} ({self.map.manoeuvre} at "
                               f"{self.map.sample_rate_hz:g} Hz, {len(self.map.sample_indices)} "
                               f"informative samples), unit {self.parameter_hash[:12]}"
                               + f"; healthy baseline {self._baseline_note()}")

    def _baseline_note(self) -> str:
        """What the node does with the unit's healthy baseline (log line, ``/diagnostics``)."""
        if self.baseline is not None:
            return f"subtracted: {self.baseline.summary()}"
        p = self.params
        return ("not subtracted (subtract_baseline false)" if p.value("unit_path")
                and not p.value("subtract_baseline") else "none")

    def activate(self) -> None:
        self.while_active(self.create_subscription(self._in_type, STATOR_CURRENTS,
                                                   self._on_chunk, STATOR_CURRENTS_QOS))
        self.while_active(self.create_timer(0.1, self._expire, self._timer_group))
        self.get_logger().info(f"ready: map {self.map.map_id}")

    def deactivate(self) -> None:
        pending = list(self.intake.pending_ids)
        if pending:
            self.dropped_on_deactivate += len(pending)
            self.intake = ManoeuvreIntake({"map": self.map}, baseline=self.baseline,
                                          timeout_s=self.params.value("chunk_timeout_s"),
                                          max_pending=self.params.value("max_pending"))
            self.get_logger().warning(f"deactivated: dropped manoeuvre(s) {pending} still "
                                      "being assembled")

    def release(self) -> None:
        self.map = self.baseline = self.intake = None

    @property
    def assembler(self) -> Any:
        """The intake's :class:`~mfdi_core.bags.stream.ManoeuvreAssembler` (its counts)."""
        return self.intake.assembler

    def _set_timeout(self, value: float) -> None:
        if self.intake is not None:
            self.intake.timeout_s = float(value)

    def _problem(self, text: str) -> None:
        self.last_problem = text
        self._problem_t = time.monotonic()
        self.get_logger().warning(text)
        self.updater.force_update()

    def _on_chunk(self, msg: Any) -> None:
        self._handle(self.intake.add_message(msg))

    def _expire(self) -> None:
        self._handle(self.intake.expire())

    def _handle(self, results: list) -> None:
        for r in results:
            if isinstance(r, Rejection):
                self._reject(r)
                continue
            man, values = r.manoeuvre, r.values["map"]
            out = self._out_type()
            out.header.stamp.sec, out.header.stamp.nanosec = divmod(int(man.stamp_ns), 10**9)
            out.manoeuvre_id = int(man.manoeuvre_id)
            out.map_id = str(self.map.map_id)
            out.parameter_hash = self.parameter_hash
            out.sample_indices = as_array("I", self.map.sample_indices)
            out.values = as_array("d", values)
            self._pub.publish(out)
            self.published += 1
            self.last_published = {"manoeuvre_id": man.manoeuvre_id, "samples": man.n_samples,
                                   "chunks": man.n_chunks, "duplicates": man.duplicates}
            self.get_logger().info(f"manoeuvre {man.manoeuvre_id} compressed: {man.n_samples} "
                                   f"samples from {man.n_chunks} chunks -> {values.size} values")

    def _reject(self, r: Rejection) -> None:
        if r.step == CHUNK:
            self._problem(f"rejected StatorCurrents (manoeuvre {r.manoeuvre_id}, "
                          f"first_sample {r.first_sample}): {r.reason}")
        elif r.step == DROPPED:
            self._problem(f"dropped manoeuvre {r.manoeuvre_id}: {r.reason}")
        else:  # BASELINE or "map": the complete manoeuvre refused
            self.rejected_manoeuvres += 1
            self._problem(f"rejected manoeuvre {r.manoeuvre_id}: {r.reason}")

    def _diag(self, st: diag.Status) -> None:
        recent = time.monotonic() - self._problem_t <= float(self.params.value("warn_hold_s"))
        if recent and self.last_problem:
            st.summary(diag.WARN, self.last_problem)
        else:
            st.summary(diag.OK, f"map {self.map.map_id} loaded; {self.published} manoeuvres "
                       "compressed")
        st.add("map_id", self.map.map_id)
        st.add("parameter_hash", self.parameter_hash)
        st.add("healthy_baseline", "none" if self.baseline is None else
               f"{self.baseline.manoeuvres} manoeuvres, {self.baseline.manoeuvre}")
        st.add("subtract_baseline", bool(self.params.value("subtract_baseline")))
        st.add("published", self.published)
        for key, val in self.intake.stats.items():
            st.add(f"chunks_{key}" if key in ("duplicates", "rejected", "late") else key, val)
        st.add("rejected_manoeuvres", self.rejected_manoeuvres)
        st.add("dropped_on_deactivate", self.dropped_on_deactivate)
        st.add("pending", self.intake.pending_ids)
        st.add("last_problem", self.last_problem)


def main(args: list[str] | None = None) -> int:
    return run_node(CompressionNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
