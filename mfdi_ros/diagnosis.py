"""``diagnosis`` node: multifidelity Bayesian fault identification on each compressed manoeuvre.

On every ``CompressedSignal`` (checked against the loaded ``EncodingMap``: ``map_id``, x̂,
lengths, finite values) it runs :class:`mfdi_core.fdi.Diagnoser` with *service-backed* models,
one :class:`mfdi_ros.model_client.ServiceModel` per fidelity: callables that send the batch of
fault vectors to ``EvaluateModel`` on the LF and HF model services and raise on absence,
timeout or ``success: false`` (the Diagnoser records a failed evaluation and carries on with
what it has). Each fidelity may be served by a *pool* of model_server instances with their own
service names (``pools.lf`` / ``pools.hf``; default: the single ``services.*`` name): a batch
of ``q`` candidates (parameter ``q``) is split across the discovered servers and evaluated
concurrently, and a failed server's share is retried on another one (see
:mod:`mfdi_ros.model_client`). It publishes the ``FaultEstimate`` (reliable, transient-local:
late joiners get the latest) and ``/diagnostics``: one status per fault mode
(``"mfdi: friction"``, …, level from the ``thresholds.*`` parameters) plus its own health and
one status per model service.

Threading (platform spec §4.4): the subscription, the service clients and the timers are in
separate callback groups on a ``MultiThreadedExecutor``; the Diagnoser runs in a worker thread,
so the executor keeps delivering service responses, parameter requests and ``/diagnostics``
while a diagnosis is in progress. A newer manoeuvre arriving meanwhile waits (only the latest is
kept). Nothing about a model server is cached beyond its name and its client: a server
that is killed (even mid-request) and restarted is used again by the same client as soon as
DDS rediscovers it; ``/diagnostics`` reports ``servers_discovered`` per fidelity.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from mfdi_core.bayes.loop import METHODS
from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.ema.simulation import FIDELITIES
from mfdi_ros import diagnostics as diag
from mfdi_ros.compression import load_map
from mfdi_ros.model_client import ServiceModel
from mfdi_ros.node_common import Params, run_node
from mfdi_ros.topics import (
    COMPRESSED,
    COMPRESSED_QOS,
    FAULT_ESTIMATE,
    FAULT_ESTIMATE_QOS,
    MODEL_SERVICE,
)

NODE_NAME = "mfdi_diagnosis"
#: Default thresholds on k per fault mode; > 1 disables a level (k7 is a phase, not a severity).
DEFAULT_WARN = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0]
DEFAULT_ERROR = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0]


def _check_thresholds(value: Any) -> None:
    v = list(value)
    if len(v) != N_FAULTS or not all(np.isfinite(x) and x >= 0 for x in v):
        raise ValueError(f"needs {N_FAULTS} finite values >= 0, got {v}")


def _check_pool(value: Any) -> None:
    names = [str(x) for x in value if str(x)]
    if len(set(names)) != len(names):
        raise ValueError(f"service names must be distinct, got {names}")
    if not all(x.startswith("/") or x[0].isalpha() for x in names):
        raise ValueError(f"not service names: {names}")


def _check_costs(value: Any) -> None:
    v = [float(x) for x in value]
    if v == [0.0]:
        return
    if len(v) != len(FIDELITIES) or not all(np.isfinite(x) and x > 0 for x in v):
        raise ValueError(f"needs [0.0] (measured) or {len(FIDELITIES)} positive costs, got {v}")


class DiagnosisNode(Node):
    """``CompressedSignal`` in, ``FaultEstimate`` and ``/diagnostics`` out."""

    def __init__(self, encoding_map: Any = None, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        from mfdi_msgs.msg import CompressedSignal, FaultEstimate

        p = self.params = Params(self)
        p.declare("method", "nm-mfei", "inference method: nm-mfei, mfei or ego",
                  choices=METHODS)
        p.declare("budget", 60.0, "diagnosis budget in HF-equivalent evaluations (> 0)",
                  float_range=(1e-3, 1e6))
        p.declare("seed", 0, "seed of the inference (initial design, optimiser)",
                  int_range=(0, 2**31 - 1))
        p.declare("map_path", "", "encoding map file ('' = the packaged default map)",
                  read_only=True)
        p.declare("costs", [0.0], "relative cost per evaluation of each fidelity, low to high "
                  "([0.0] = measured: mean time per fault vector of earlier successful calls, "
                  "or the Diagnoser's own measurement on the first diagnosis)",
                  validate=_check_costs)
        p.declare("q", 1, "candidate fault vectors evaluated together per iteration "
                  "(Kriging believer batch; > 1 keeps several model servers busy)",
                  int_range=(1, 64))
        p.declare("max_wall_s", 0.0, "stop a diagnosis after this many seconds (0 = no limit)",
                  float_range=(0.0, 86400.0))
        for fid in FIDELITIES:
            p.declare(f"services.{fid}", MODEL_SERVICE[fid], f"{fid.upper()} model service",
                      read_only=True)
            p.declare(f"pools.{fid}", [""], f"{fid.upper()} model service names, one per "
                      f"model_server instance; a batch is split across them (['']: only "
                      f"services.{fid})", read_only=True, validate=_check_pool)
            p.declare(f"timeouts.{fid}_per_vector_s", 5.0 if fid == "lf" else 30.0,
                      f"{fid.upper()} call timeout per fault vector in a request [s]",
                      float_range=(1e-3, 3600.0), on_change=self._set_timeouts)
        p.declare("timeouts.base_s", 2.0, "fixed part of every model call timeout [s]",
                  float_range=(0.0, 3600.0), on_change=self._set_timeouts)
        p.declare("timeouts.discovery_s", 1.0, "wait this long for an undiscovered service",
                  float_range=(0.0, 600.0), on_change=self._set_timeouts)
        p.declare("thresholds.warn", list(DEFAULT_WARN), "per fault mode: WARN when k >= value "
                  "(> 1 never)", validate=self._check_warn)
        p.declare("thresholds.error", list(DEFAULT_ERROR), "per fault mode: ERROR when k >= "
                  "value (> 1 never)", validate=self._check_error)
        p.declare("status_prefix", "mfdi", "fault-mode status names are '<prefix>: <mode>'")
        p.declare("warn_hold_s", 10.0, "keep health WARN this long after a rejected input",
                  float_range=(0.0, 86400.0))

        self.map = encoding_map if encoding_map is not None else load_map(p.value("map_path"))
        self._indices = np.asarray(self.map.sample_indices, dtype=np.int64)
        self._estimate_type = FaultEstimate
        self._sub_group = MutuallyExclusiveCallbackGroup()
        self._client_group = ReentrantCallbackGroup()
        self._timer_group = MutuallyExclusiveCallbackGroup()
        self.models = [ServiceModel(self, fid, self.service_names(fid), self.map.map_id,
                                    len(self._indices), self._client_group)
                       for fid in FIDELITIES]
        self._set_timeouts()
        self._pub = self.create_publisher(FaultEstimate, FAULT_ESTIMATE, FAULT_ESTIMATE_QOS)
        self._sub = self.create_subscription(CompressedSignal, COMPRESSED, self._on_signal,
                                             COMPRESSED_QOS, callback_group=self._sub_group)
        self._cv = threading.Condition()
        self._pending: tuple[int, np.ndarray] | None = None
        self._busy: int | None = None
        self._stop = threading.Event()
        self.diagnoses = self.failed = self.rejected = self.superseded = 0
        self.last_result: Any = None
        self.last_manoeuvre_id: int | None = None
        self.last_error = ""
        self.last_reject = ""
        self._reject_t = -1e18
        self.updater = diag.Updater(self, hardware_id="mfdi", callback_group=self._timer_group)
        self.updater.add("health", self._diag_health)
        for m in self.models:
            self.updater.add(f"model_service_{m.fidelity}",
                             lambda st, m=m: self._diag_model(st, m))
        self.updater.add_extra(self._fault_statuses)
        self._worker = threading.Thread(target=self._work, daemon=True, name="diagnoser")
        self._worker.start()
        FaultEstimate()  # warm up
        self.get_logger().info(f"ready: map {self.map.map_id}, method {p.value('method')}, "
                               f"budget {p.value('budget')}")

    # -- parameters ------------------------------------------------------------------------
    def service_names(self, fidelity: str) -> list[str]:
        """The pool of service names of one fidelity (``pools.*``, else ``services.*``)."""
        pool = [str(x) for x in self.params.value(f"pools.{fidelity}") if str(x)]
        return pool or [str(self.params.value(f"services.{fidelity}"))]

    def _set_timeouts(self, _value: Any = None) -> None:
        if not hasattr(self, "models"):
            return
        for m in self.models:
            m.timeout_base_s = float(self.params.value("timeouts.base_s"))
            m.timeout_per_k_s = float(self.params.value(f"timeouts.{m.fidelity}_per_vector_s"))
            m.discovery_s = float(self.params.value("timeouts.discovery_s"))

    def _check_warn(self, value: Any) -> None:
        _check_thresholds(value)
        if self.has_parameter("thresholds.error"):
            err = list(self.params.value("thresholds.error"))
            if any(w > e for w, e in zip(value, err, strict=True)):
                raise ValueError(f"a WARN threshold exceeds its ERROR threshold {err}")

    def _check_error(self, value: Any) -> None:
        _check_thresholds(value)
        warn = list(self.params.value("thresholds.warn"))
        if any(w > e for w, e in zip(warn, value, strict=True)):
            raise ValueError(f"an ERROR threshold is below its WARN threshold {warn}")

    # -- input -----------------------------------------------------------------------------
    def _reject(self, text: str) -> None:
        self.rejected += 1
        self.last_reject = text
        self._reject_t = time.monotonic()
        self.get_logger().warning(text)
        self.updater.force_update()

    def check_signal(self, msg: Any) -> np.ndarray:
        """The values of a compatible ``CompressedSignal``; ``ValueError`` saying why not."""
        if msg.map_id != self.map.map_id:
            raise ValueError(f"foreign map_id '{msg.map_id}' (this node diagnoses with map "
                             f"'{self.map.map_id}')")
        idx = np.asarray(msg.sample_indices, dtype=np.int64)
        values = np.asarray(msg.values, dtype=np.float64)
        if idx.shape != self._indices.shape or not np.array_equal(idx, self._indices):
            raise ValueError(f"sample_indices ({idx.size}) differ from the map's x_hat "
                             f"({self._indices.size})")
        if values.shape != idx.shape:
            raise ValueError(f"{values.size} values for {idx.size} sample indices")
        if not np.all(np.isfinite(values)):
            raise ValueError("values contain NaN/inf")
        return values

    def _on_signal(self, msg: Any) -> None:
        try:
            values = self.check_signal(msg)
        except ValueError as exc:
            self._reject(f"rejected CompressedSignal (manoeuvre {msg.manoeuvre_id}): {exc}")
            return
        with self._cv:
            if self._pending is not None:
                self.superseded += 1
                self.get_logger().warning(f"manoeuvre {self._pending[0]} superseded by "
                                          f"{msg.manoeuvre_id} before its diagnosis started")
            self._pending = (int(msg.manoeuvre_id), values)
            self._cv.notify()

    # -- the worker ------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._stop.is_set():
                    self._cv.wait(0.5)
                if self._stop.is_set():
                    return
                job, self._pending = self._pending, None
                self._busy = job[0]
            try:
                self.diagnose(*job)
            except Exception as exc:  # never lose the worker: report and wait for the next
                self.failed += 1
                self.last_error = f"diagnosis of manoeuvre {job[0]} failed: {exc!r}"
                self.get_logger().error(self.last_error)
            finally:
                self._busy = None

    def diagnose(self, manoeuvre_id: int, values: np.ndarray) -> Any:
        """Run one diagnosis (in the worker thread) and publish its results."""
        from mfdi_core.fdi import Diagnoser

        p = self.params
        method, budget, seed = p.value("method"), float(p.value("budget")), int(p.value("seed"))
        for m in self.models:
            m.run_failures = 0
        self.get_logger().info(f"diagnosing manoeuvre {manoeuvre_id} ({method}, budget "
                               f"{budget:g})")
        t0 = time.perf_counter()
        options: dict[str, Any] = {}
        costs = [float(c) for c in p.value("costs")]
        if not any(costs):
            # measured: from the successful calls of earlier diagnoses when there are some, so
            # that time-outs of a dead server do not inflate a level's cost (and the budget)
            learned = [m.cost_per_vector() for m in self.models]
            costs = [float(c) for c in learned] if all(learned) else []
        if costs:
            options["costs"] = costs[-1:] if method == "ego" else costs
        if int(p.value("q")) > 1:
            options["q"] = int(p.value("q"))
        if float(p.value("max_wall_s")) > 0:
            options["max_wall_s"] = float(p.value("max_wall_s"))
        try:
            result = Diagnoser(self.map, self.models, method=method, budget=budget,
                               seed=seed, **options).diagnose(values)
            if result.k is None or not np.all(np.isfinite(np.asarray(result.k, float))):
                raise RuntimeError(f"no successful model evaluation (stop reason: "
                                   f"{getattr(result, 'stop_reason', '?')})")
        except Exception as exc:
            self.failed += 1
            reasons = "; ".join(f"{m.fidelity}: {m.last_error}" for m in self.models
                                if m.last_error)
            self.last_error = (f"diagnosis of manoeuvre {manoeuvre_id} failed: "
                               f"{type(exc).__name__}: {exc}" + (f" ({reasons})" if reasons
                                                                 else ""))
            self.get_logger().error(self.last_error)
            self.updater.force_update()
            return None
        self.diagnoses += 1
        self.last_error = ""
        self.last_result, self.last_manoeuvre_id = result, manoeuvre_id
        self._publish(manoeuvre_id, result)
        k = np.asarray(result.k, dtype=float)
        self.get_logger().info(
            f"manoeuvre {manoeuvre_id}: k={np.round(k, 3).tolist()}, "
            f"delta*={result.discrepancy:.4g}, "
            f"evaluations={list(result.evaluations)}, {time.perf_counter() - t0:.1f} s")
        self.updater.force_update()
        return result

    def _publish(self, manoeuvre_id: int, result: Any) -> None:
        msg = self._estimate_type()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.manoeuvre_id = int(manoeuvre_id)
        msg.names = [str(n) for n in result.names]
        msg.k = [float(v) for v in result.k]
        msg.discrepancy = float(result.discrepancy)
        msg.method = str(result.method).upper()
        msg.evaluations = [int(v) for v in result.evaluations]
        msg.model_cost_s = float(result.model_cost_s)
        msg.elapsed_s = float(result.elapsed_s)
        msg.converged = bool(result.converged)
        self._pub.publish(msg)

    # -- diagnostics -----------------------------------------------------------------------
    def _diag_health(self, st: diag.Status) -> None:
        recent = time.monotonic() - self._reject_t <= float(self.params.value("warn_hold_s"))
        failing = [m for m in self.models if m.run_failures]
        if self.last_error:
            st.summary(diag.ERROR, self.last_error)
        elif not any(m.available() for m in self.models) and self._busy is None:
            st.summary(diag.ERROR, "no model service reachable ("
                       + ", ".join(m.service_name for m in self.models) + ")")
        elif recent and self.last_reject:
            st.summary(diag.WARN, self.last_reject)
        elif failing and self.last_result is not None:
            st.summary(diag.WARN, "last diagnosis had failed model calls: " + "; ".join(
                f"{m.fidelity}: {m.run_failures} failed ({m.last_error or 'recovered'})"
                for m in failing))
        elif self._busy is not None:
            st.summary(diag.OK, f"diagnosing manoeuvre {self._busy}")
        else:
            st.summary(diag.OK, f"map {self.map.map_id} loaded; {self.diagnoses} diagnoses")
        st.add("map_id", self.map.map_id)
        st.add("method", self.params.value("method"))
        st.add("budget", self.params.value("budget"))
        st.add("diagnoses", self.diagnoses)
        st.add("failed", self.failed)
        st.add("inputs_rejected", self.rejected)
        st.add("superseded", self.superseded)
        st.add("busy", self._busy if self._busy is not None else "")
        if self.last_result is not None:
            r = self.last_result
            st.add("last_manoeuvre_id", self.last_manoeuvre_id)
            st.add("last_elapsed_s", f"{float(r.elapsed_s):.3f}")
            st.add("last_discrepancy", f"{float(r.discrepancy):.6g}")
            st.add("last_evaluations", list(r.evaluations))

    def _diag_model(self, st: diag.Status, m: ServiceModel) -> None:
        ready = m.ready_servers()
        if not ready:
            st.summary(diag.WARN, f"{m.service_name}: no server discovered")
        elif m.last_error:
            st.summary(diag.WARN, f"{m.service_name}: last call failed: {m.last_error}")
        elif len(ready) < len(m.servers):
            st.summary(diag.WARN, f"{len(ready)} of {len(m.servers)} servers reachable "
                       f"({', '.join(s.name for s in ready)})")
        else:
            st.summary(diag.OK, f"{m.service_name} reachable")
        st.add("service", m.service_name)
        st.add("servers_discovered", f"{len(ready)}/{len(m.servers)}")
        st.add("calls", m.calls)
        st.add("failures", m.failures)
        st.add("fault_vectors", m.vectors)
        st.add("last_latency_s", f"{m.last_latency_s:.4f}")
        st.add("mean_latency_s", f"{m.total_s / m.calls:.4f}" if m.calls else "")
        for s in m.servers:
            st.add(f"requests[{s.name}]", f"{s.requests} ({s.failures} failed)")

    def fault_levels(self, k: Any) -> list[bytes]:
        """The /diagnostics level of each fault mode for the fault vector ``k``."""
        warn = list(self.params.value("thresholds.warn"))
        err = list(self.params.value("thresholds.error"))
        return [diag.ERROR if v >= e else diag.WARN if v >= w else diag.OK
                for v, w, e in zip(k, warn, err, strict=True)]

    def _fault_statuses(self) -> list[diag.Status]:
        r = self.last_result
        if r is None:
            return []
        prefix = self.params.value("status_prefix")
        warn = list(self.params.value("thresholds.warn"))
        err = list(self.params.value("thresholds.error"))
        out = []
        for name, v, lvl, w, e in zip(r.names, r.k, self.fault_levels(r.k), warn, err,
                                      strict=True):
            st = self.updater.status(f"{prefix}: {name}")
            st.summary(lvl, f"k={float(v):.3f} ({diag.level_name(lvl)}; WARN >= {w:g}, "
                       f"ERROR >= {e:g})")
            st.add("k", f"{float(v):.6g}")
            st.add("manoeuvre_id", self.last_manoeuvre_id)
            st.add("discrepancy", f"{float(r.discrepancy):.6g}")
            st.add("method", str(r.method).upper())
            st.add("threshold_warn", w)
            st.add("threshold_error", e)
            out.append(st)
        return out

    def close(self) -> None:
        """Stop the worker thread (an in-progress diagnosis is abandoned at its next call)."""
        self._stop.set()
        for m in self.models:
            m.closing = True
        with self._cv:
            self._cv.notify_all()
        self._worker.join(timeout=2.0)


def main(args: list[str] | None = None) -> int:
    return run_node(DiagnosisNode, args,
                    executor_factory=lambda: MultiThreadedExecutor(num_threads=4))


if __name__ == "__main__":
    raise SystemExit(main())
