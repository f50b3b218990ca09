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

Local stage (``local_stage: full``, the default; ``map``; ``none`` = the paper's scheme alone):
after the global stage the Diagnoser fits, with bounded Gauss–Newton on the HF model servers
(:class:`mfdi_core.fdi.local_stage.LocalStage`, at most ``local_budget`` HF runs, each row its
own switching realisation through ``EvaluateModel.realisations``; noise model: switching plus
``sensor_noise`` A), every sample of I and phases A, B of the manoeuvre (``full``: the node
reassembles the manoeuvre from ``/ema/stator_currents`` itself, as the compression node does,
keeps the latest ``MAX_RAW`` and asks the HF servers for ``map_id`` ``full:current+phase_a+
phase_b``), or the map's values (``map``; also a ``full`` diagnosis whose raw currents did not
arrive within ``RAW_WAIT_S``: logged, counted in ``local_fallbacks``). It gives every fault a
standard deviation and a 95 % interval and the fit its adequacy (χ²/ν and p-value), published in
``FaultEstimate``. The fault-mode levels then come from the interval
(:meth:`DiagnosisNode.fault_states`): WARN / ERROR when the *lower* 95 % bound reaches the
threshold, so noise alone never raises an alarm; a fault whose interval is wider than
``thresholds.max_interval_width`` (2·1.96·k_std, before clipping to [0, 1]) or whose sd is
unknown is reported "not identifiable" (level OK unless the lower bound still clears a
threshold); ``"<prefix>: model adequacy"`` is WARN when the p-value is below
``thresholds.adequacy_p_value`` (the residual is not explained by the noise model: another basin
or a model-form error). Without a local stage the levels are the paper's point-estimate rule (k
≥ threshold).

A calibrated unit (``unit_path``, the YAML of ``mfdi calibrate``; give the compression node the
same): the map is the unit's, the sensor noise its calibrated one, and its healthy baseline
(:mod:`mfdi_core.fdi.baseline`) is subtracted from the raw currents (the compression node
subtracts it before the map) with its variance in the local stage's noise model.

Threading (platform spec §4.4): the subscription, the service clients and the timers are in
separate callback groups on a ``MultiThreadedExecutor``; the Diagnoser runs in a worker thread,
so the executor keeps delivering service responses, parameter requests and ``/diagnostics``
while a diagnosis is in progress. Nothing about a model server is cached beyond its name and its
client: a server that is killed (even mid-request) and restarted is used again by the same
client as soon as DDS rediscovers it; ``/diagnostics`` reports ``servers_discovered`` per
fidelity.

Load beyond the diagnosis rate (bags replayed faster than real time, a fast manoeuvre
schedule): manoeuvres that arrive while a diagnosis runs wait in a bounded FIFO queue of
``queue_depth`` complete manoeuvres (default 1: only the newest waits). When a manoeuvre
arrives and the queue is full, the *oldest waiting* one is skipped (newest first: the health
state the monitor reports is always the most recent one it could diagnose), never the one in
progress. With ``fuse_manoeuvres: M > 1`` a skipped manoeuvre is not lost: each queued job
carries the latest M accepted signals, so the next diagnosis fuses the backlog of one health
state (the ``skipped_fused`` count says how many skipped manoeuvres entered a later fused
diagnosis). Every skip is counted and reported: ``"<node>: queue"`` on ``/diagnostics``
(``received``, ``rejected``, ``diagnosed``, ``failed``, ``in_progress``, ``queued``,
``skipped``, ``skipped_fused``, ``last_skipped_id``, ``queue_depth``; WARN while a skip
happened within ``warn_hold_s``), a DEBUG line per skip and a WARN line at most every
``skip_log_period_s`` with the running total. The counters always satisfy ``received =
rejected + diagnosed + failed + skipped + queued + in_progress``. Memory stays flat: the queue,
the fusion window and the record of recently skipped ids are bounded, and only the latest
result is kept.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from mfdi_core.bayes.loop import METHODS
from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.ema.simulation import FIDELITIES
from mfdi_ros import diagnostics as diag
from mfdi_ros.compression import load_unit_map
from mfdi_ros.model_client import RealisationServiceModel, ServiceModel
from mfdi_ros.node_common import Params, run_node
from mfdi_ros.topics import (
    COMPRESSED,
    COMPRESSED_QOS,
    FAULT_ESTIMATE,
    FAULT_ESTIMATE_QOS,
    MODEL_SERVICE,
    STATOR_CURRENTS,
    STATOR_CURRENTS_QOS,
)

NODE_NAME = "mfdi_diagnosis"
#: Default thresholds on k per fault mode; > 1 disables a level (k7 is a phase, not a severity).
DEFAULT_WARN = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0]
DEFAULT_ERROR = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0]
#: What the local stage compares: "full" (every sample of I and the phase currents, from the
#: node's own reassembly of StatorCurrents; the map's values when the raw currents of a
#: manoeuvre did not arrive), "map" (the CompressedSignal's values), "none" (the paper's global
#: scheme alone).
LOCAL_STAGES = ("full", "map", "none")
#: Completed raw manoeuvres kept for the full-signal local stage (newest last).
MAX_RAW = 16
#: How long a diagnosis waits for the raw currents of its manoeuvre to complete [s].
RAW_WAIT_S = 2.0
#: Two-sided 95 % normal quantile (the interval of FaultEstimate.k_low / k_high).
Z95 = 1.959963984540054
#: Fewest HF runs a local stage can do its coarse and one fine fit in (LocalStage defaults).
MIN_LOCAL_BUDGET = 180
#: Bounds of ``queue_depth`` and ``fuse_manoeuvres`` (the queue and window never hold more).
MAX_QUEUE_DEPTH = 64
MAX_FUSE = 64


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
        p.declare("budget", 30.0, "global-stage budget in HF-equivalent evaluations (> 0)",
                  float_range=(1e-3, 1e6))
        p.declare("seed", 0, "seed of the inference (initial design, optimiser)",
                  int_range=(0, 2**31 - 1))
        p.declare("map_path", "", "encoding map file ('' = the packaged default map)",
                  read_only=True)
        p.declare("costs", [0.0], "relative cost per evaluation of each fidelity, low to high "
                  "([0.0] = measured: mean time per fault vector of earlier successful calls, "
                  "or the Diagnoser's own measurement on the first diagnosis)",
                  validate=_check_costs)
        p.declare("charge_decisions", True, "with measured costs, each level's cost per "
                  "evaluation includes the loop's mean decision time per chosen point, and the "
                  "budget the loop's time (mfdi_core.bayes.loop, 'Budget accounting'; the costs "
                  "are then measured in each diagnosis, a model time-out included); false = "
                  "model time only, learned from earlier calls")
        p.declare("q", 1, "candidate fault vectors evaluated together per iteration "
                  "(Kriging believer batch; > 1 keeps several model servers busy)",
                  int_range=(1, 64))
        p.declare("max_wall_s", 0.0, "stop the global stage after this many seconds (0 = no "
                  "limit; the local stage is bounded by local_budget)",
                  float_range=(0.0, 86400.0))
        p.declare("local_stage", "full", "local stage after the global one (k_std, 95 % "
                  "interval, adequacy): 'full' (Gauss-Newton on every sample of I and the phase "
                  "currents, reassembled here from StatorCurrents; the map's values for a "
                  "manoeuvre whose currents did not arrive), 'map' (on the map's values) or "
                  "'none' (the paper's scheme alone)", choices=LOCAL_STAGES)
        p.declare("local_budget", 800, "most HF runs of the local stage",
                  int_range=(MIN_LOCAL_BUDGET, 1_000_000))
        p.declare("sensor_noise", 0.02, "sd of the current sensor noise of the reference [A] "
                  "(the local stage's noise model adds the switching noise; with unit_path the "
                  "unit's calibrated one replaces it)", float_range=(0.0, 10.0))
        p.declare("unit_path", "", "the unit's parameter YAML (mfdi calibrate): its map unless "
                  "map_path, its calibrated sensor noise and its healthy baseline (subtracted "
                  "from the raw currents, its variance added to the local stage's noise; set "
                  "the same on the compression node) ('' = none)", read_only=True)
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
        p.declare("thresholds.max_interval_width", 0.5, "a fault whose 95 % interval "
                  "(2 x 1.96 x k_std) is wider than this is reported 'not identifiable'",
                  float_range=(1e-6, 100.0))
        p.declare("thresholds.adequacy_p_value", 1e-3, "'<prefix>: model adequacy' is WARN when "
                  "the chi2 p-value of the local fit is below this", float_range=(0.0, 1.0))
        p.declare("fuse_manoeuvres", 1, "diagnose the latest M accepted manoeuvres together "
                  "(a sliding window over one health state: joint likelihood, sd ~ 1/sqrt(M) "
                  "for the reference's noise); 1 = each manoeuvre alone",
                  int_range=(1, MAX_FUSE))
        p.declare("queue_depth", 1, "complete manoeuvres waiting for the diagnosis (FIFO); a "
                  "manoeuvre arriving when the queue is full skips the oldest waiting one "
                  "(counted in /diagnostics)", int_range=(1, MAX_QUEUE_DEPTH),
                  on_change=self._trim_queue)
        p.declare("skip_log_period_s", 10.0, "log skipped manoeuvres (WARN, with the running "
                  "total) at most this often; every skip is logged at DEBUG",
                  float_range=(0.0, 86400.0))
        p.declare("status_prefix", "mfdi", "fault-mode status names are '<prefix>: <mode>'")
        p.declare("warn_hold_s", 10.0, "keep health WARN this long after a rejected input",
                  float_range=(0.0, 86400.0))

        self.map, self.baseline, self.unit_sensor_sd = \
            load_unit_map(p.value("map_path"), p.value("unit_path")) if encoding_map is None \
            else (encoding_map, None, None)
        self._indices = np.asarray(self.map.sample_indices, dtype=np.int64)
        self._estimate_type = FaultEstimate
        self._sub_group = MutuallyExclusiveCallbackGroup()
        self._client_group = ReentrantCallbackGroup()
        self._timer_group = MutuallyExclusiveCallbackGroup()
        self.models = [ServiceModel(self, fid, self.service_names(fid), self.map.map_id,
                                    len(self._indices), self._client_group)
                       for fid in FIDELITIES]
        #: the local stage's HF model: the HF pool, each row with its switching realisation
        self.local_model = RealisationServiceModel(self.models[-1])
        #: the full-signal local stage: its observation and the HF pool serving it
        from mfdi_core.bags.stream import ManoeuvreAssembler, catalogue_total
        from mfdi_core.fdi.diagnoser import local_observation
        from mfdi_core.fdi.identifiability import value_channels

        self.full_observation = local_observation("full", self.map)
        self.full_pool = ServiceModel(self, "hf", self.service_names("hf"),
                                      self.full_observation.map_id,
                                      len(value_channels(self.full_observation)),
                                      self._client_group)
        self.full_model = RealisationServiceModel(self.full_pool)
        self._assembler = ManoeuvreAssembler(timeout_s=2.0, resolve_total=catalogue_total)
        self._raw: dict[int, np.ndarray] = {}       # manoeuvre id -> full-signal values
        self._raw_cv = threading.Condition()
        self.local_fallbacks = 0
        self.last_local_observation = ""
        self._set_timeouts()
        self._pub = self.create_publisher(FaultEstimate, FAULT_ESTIMATE, FAULT_ESTIMATE_QOS)
        self._sub = self.create_subscription(CompressedSignal, COMPRESSED, self._on_signal,
                                             COMPRESSED_QOS, callback_group=self._sub_group)
        from mfdi_msgs.msg import StatorCurrents

        self._raw_group = MutuallyExclusiveCallbackGroup()
        self._raw_sub = self.create_subscription(StatorCurrents, STATOR_CURRENTS, self._on_chunk,
                                                 STATOR_CURRENTS_QOS,
                                                 callback_group=self._raw_group)
        self.create_timer(0.5, lambda: self._keep_raw(self._assembler.expire()),
                          self._raw_group)
        self._cv = threading.Condition()
        #: complete manoeuvres waiting for the worker, oldest first: (id, values or the fused
        #: window, ids of the window's rows); at most ``queue_depth``
        self._queue: deque[tuple[int, np.ndarray, tuple[int, ...]]] = deque()
        #: the latest accepted signals (id, values), newest last (the fusion window)
        self._window: deque[tuple[int, np.ndarray]] = deque(maxlen=MAX_FUSE)
        #: ids skipped recently that a later fused window may still contain
        self._skipped_recent: deque[int] = deque(maxlen=MAX_FUSE)
        self._busy: int | None = None
        self._stop = threading.Event()
        self.diagnoses = self.failed = self.rejected = 0
        self.received = self.skipped = self.skipped_fused = 0
        self.last_skipped_id: int | None = None
        self._skip_t = -1e18
        self._skip_logged_t = -1e18
        self._skips_unlogged = 0
        self.last_result: Any = None
        self.last_manoeuvre_id: int | None = None
        self.last_error = ""
        self.last_reject = ""
        self._reject_t = -1e18
        self.updater = diag.Updater(self, hardware_id="mfdi", callback_group=self._timer_group)
        self.updater.add("health", self._diag_health)
        self.updater.add("queue", self._diag_queue)
        for m in self.models:
            self.updater.add(f"model_service_{m.fidelity}",
                             lambda st, m=m: self._diag_model(st, m))
        self.updater.add_extra(self._fault_statuses)
        self.updater.add_extra(self._adequacy_statuses)
        self._worker = threading.Thread(target=self._work, daemon=True, name="diagnoser")
        self._worker.start()
        FaultEstimate()  # warm up
        self.get_logger().info(f"ready: map {self.map.map_id}, method {p.value('method')}, "
                               f"budget {p.value('budget')}, local stage "
                               f"{p.value('local_stage')} (budget {p.value('local_budget')}), "
                               f"queue depth {p.value('queue_depth')} (full: the oldest "
                               f"waiting manoeuvre is skipped), fuse {p.value('fuse_manoeuvres')}")

    # -- parameters ------------------------------------------------------------------------
    def service_names(self, fidelity: str) -> list[str]:
        """The pool of service names of one fidelity (``pools.*``, else ``services.*``)."""
        pool = [str(x) for x in self.params.value(f"pools.{fidelity}") if str(x)]
        return pool or [str(self.params.value(f"services.{fidelity}"))]

    def _set_timeouts(self, _value: Any = None) -> None:
        if not hasattr(self, "models"):
            return
        for m in [*self.models, *([self.full_pool] if hasattr(self, "full_pool") else [])]:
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
        with self._cv:
            self.received += 1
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
        mid = int(msg.manoeuvre_id)
        with self._cv:
            self.received += 1
            m = int(self.params.value("fuse_manoeuvres"))
            self._window.append((mid, values))
            while len(self._window) > m:
                self._window.popleft()
            rows = tuple(i for i, _ in self._window)
            job = values if m == 1 else np.array([v for _, v in self._window])
            self._make_room(int(self.params.value("queue_depth")) - 1, mid)
            self._queue.append((mid, job, rows))
            self._cv.notify()

    def _make_room(self, keep: int, arriving: int | None = None) -> None:
        """Skip the oldest waiting manoeuvres until at most ``keep`` wait (lock held)."""
        while len(self._queue) > max(0, keep):
            old = self._queue.popleft()[0]
            self.skipped += 1
            self.last_skipped_id = old
            self._skipped_recent.append(old)
            self._skip_t = time.monotonic()
            self._skips_unlogged += 1
            why = (f"manoeuvre {arriving} arrived" if arriving is not None
                   else "queue_depth was lowered")
            self.get_logger().debug(f"manoeuvre {old} skipped ({why}, queue full)")
        self._log_skips()

    def _log_skips(self) -> None:
        """The WARN line of the skips not logged yet, at most every ``skip_log_period_s``
        (lock held; also run by the /diagnostics timer, so the last skips are logged too)."""
        now = time.monotonic()
        if self._skips_unlogged and \
                now - self._skip_logged_t >= float(self.params.value("skip_log_period_s")):
            self.get_logger().warning(
                f"{self._skips_unlogged} manoeuvre(s) skipped since the last report, the last "
                f"{self.last_skipped_id} (queue full, queue_depth "
                f"{self.params.value('queue_depth')}: the diagnosis is slower than the "
                f"manoeuvre rate); {self.skipped} skipped of {self.received} received")
            self._skip_logged_t, self._skips_unlogged = now, 0

    def _trim_queue(self, value: Any) -> None:
        with self._cv:
            self._make_room(int(value))

    def counters(self) -> dict[str, Any]:
        """A consistent snapshot of the load counters (module doc: ``received = rejected +
        diagnosed + failed + skipped + queued + in_progress``)."""
        with self._cv:
            return {"received": self.received, "rejected": self.rejected,
                    "diagnosed": self.diagnoses, "failed": self.failed,
                    "in_progress": int(self._busy is not None), "queued": len(self._queue),
                    "skipped": self.skipped, "skipped_fused": self.skipped_fused,
                    "last_skipped_id": self.last_skipped_id,
                    "queued_ids": [q[0] for q in self._queue],
                    "busy_id": self._busy}

    # -- the worker ------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._stop.is_set():
                    self._cv.wait(0.5)
                if self._stop.is_set():
                    return
                mid, values, rows = self._queue.popleft()
                self._busy = mid
                fused = [i for i in rows if i != mid and i in self._skipped_recent]
                for i in fused:
                    self._skipped_recent.remove(i)
                self.skipped_fused += len(fused)
            result = None
            try:
                result = self._run(mid, values, rows)
            except Exception as exc:  # never lose the worker: report and wait for the next
                self.last_error = f"diagnosis of manoeuvre {mid} failed: {exc!r}"
                self.get_logger().error(self.last_error)
            finally:
                with self._cv:
                    if result is None:
                        self.failed += 1
                    else:
                        self.diagnoses += 1
                    self._busy = None
                self.updater.force_update()

    def diagnose(self, manoeuvre_id: int, values: np.ndarray) -> Any:
        """Run one diagnosis now (in the calling thread, outside the queue), publish its
        results and count it; the result, or None when it failed (``last_error`` says why)."""
        result = None
        try:
            result = self._run(manoeuvre_id, values)
        finally:
            with self._cv:
                if result is None:
                    self.failed += 1
                else:
                    self.diagnoses += 1
            self.updater.force_update()
        return result

    def _run(self, manoeuvre_id: int, values: np.ndarray,
             rows: tuple[int, ...] | None = None) -> Any:
        """One diagnosis and its publication; None when it failed (not counted here).
        ``rows``: the manoeuvre ids of ``values``' rows (a fused window), default the one."""
        from mfdi_core.fdi import Diagnoser

        p = self.params
        method, budget, seed = p.value("method"), float(p.value("budget")), int(p.value("seed"))
        for m in self.models:
            m.run_failures = 0
        fused = 1 if np.ndim(values) == 1 else int(np.shape(values)[0])
        self.get_logger().info(f"diagnosing manoeuvre {manoeuvre_id} ({method}, budget "
                               f"{budget:g}" + (f", fused with the {fused - 1} before it"
                                                if fused > 1 else "") + ")")
        t0 = time.perf_counter()
        options: dict[str, Any] = {}
        costs = [float(c) for c in p.value("costs")]
        charge = bool(p.value("charge_decisions"))
        if charge:
            options["charge_decisions"] = True
        if not any(costs) and charge:
            costs = []                  # measured by the Diagnoser: model plus decision time
        elif not any(costs):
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
        stage, local_ref = self._local_for(manoeuvre_id, rows or (manoeuvre_id,))
        try:
            result = Diagnoser(self.map, self.models, method=method, budget=budget,
                               seed=seed, local_stage=stage,
                               **options).diagnose(values, local_ref)
            if result.k is None or not np.all(np.isfinite(np.asarray(result.k, float))):
                raise RuntimeError(f"no successful model evaluation (stop reason: "
                                   f"{getattr(result, 'stop_reason', '?')})")
        except Exception as exc:
            reasons = "; ".join(f"{m.fidelity}: {m.last_error}" for m in self.models
                                if m.last_error)
            self.last_error = (f"diagnosis of manoeuvre {manoeuvre_id} failed: "
                               f"{type(exc).__name__}: {exc}" + (f" ({reasons})" if reasons
                                                                 else ""))
            self.get_logger().error(self.last_error)
            return None
        self.last_error = ""
        self.last_result, self.last_manoeuvre_id = result, manoeuvre_id
        self._publish(manoeuvre_id, result)
        k = np.asarray(result.k, dtype=float)
        self.get_logger().info(
            f"manoeuvre {manoeuvre_id}: k={np.round(k, 3).tolist()}, "
            + ("" if result.k_std is None else
               f"k_std={np.round(np.asarray(result.k_std, float), 3).tolist()}, "
               f"chi2/nu={_finite_or_nan((result.adequacy or {}).get('chi2_ratio')):.3g}, "
               f"local runs {result.local_evaluations} ({result.local_stop}), ")
            + f"delta*={result.discrepancy:.4g}, "
            f"evaluations={list(result.evaluations)}, {time.perf_counter() - t0:.1f} s")
        return result

    def local_stage(self, full: bool = False) -> Any:
        """The :class:`~mfdi_core.fdi.local_stage.LocalStage` of the next diagnosis (None for
        ``local_stage: none``): on the map's values, or (``full``) on every sample of I and
        the phase currents; the HF service pool; the noise model."""
        from mfdi_core.fdi.identifiability import NoiseModel
        from mfdi_core.fdi.local_stage import LocalStage

        p = self.params
        if p.value("local_stage") == "none":
            return None
        model = self.full_model if full else self.local_model
        model.reset()
        sensor = float(p.value("sensor_noise")) if self.unit_sensor_sd is None \
            else self.unit_sensor_sd
        share = 0.0 if self.baseline is None else self.baseline.share
        return LocalStage(model=model, observation=self.full_observation if full else self.map,
                          noise=NoiseModel(sensor_sd=sensor, baseline_share=share),
                          max_evals=int(p.value("local_budget")))

    def _local_for(self, manoeuvre_id: int, rows: tuple[int, ...]
                   ) -> tuple[Any, np.ndarray | None]:
        """(local stage, its reference) of one job: the full signal when ``local_stage: full``
        and the raw currents of every row arrived, else the map's values (a fallback, counted
        in ``local_fallbacks`` and logged)."""
        kind = str(self.params.value("local_stage"))
        if kind == "full":
            raw = self._raw_for(rows, RAW_WAIT_S)
            if raw is not None:
                self.last_local_observation = "full"
                return self.local_stage(full=True), raw[0] if len(rows) == 1 else raw
            self.local_fallbacks += 1
            self.get_logger().warning(
                f"manoeuvre {manoeuvre_id}: no complete raw currents of manoeuvre(s) "
                f"{', '.join(map(str, rows))} on {STATOR_CURRENTS} (local stage on the map's "
                f"values instead; {self.local_fallbacks} such so far)")
        self.last_local_observation = kind if kind == "none" else "map"
        return self.local_stage(), None

    # -- raw currents (the full-signal local stage) ----------------------------------------
    def _on_chunk(self, msg: Any) -> None:
        from mfdi_core.bags.stream import chunk_from_message

        if self.params.value("local_stage") != "full":  # only the full-signal stage uses them
            return
        try:
            done = self._assembler.add(chunk_from_message(msg))
        except ValueError as exc:  # the compression node reports bad chunks; keep quiet here
            self.get_logger().debug(f"raw chunk of manoeuvre {msg.manoeuvre_id} ignored: {exc}")
            return
        self._keep_raw(done)

    def _keep_raw(self, results: list) -> None:
        """Keep the full-signal values of completed manoeuvres (the newest MAX_RAW)."""
        from mfdi_core.bags.stream import DroppedManoeuvre, local_values

        for r in results:
            if isinstance(r, DroppedManoeuvre):
                continue
            try:
                if self.baseline is not None:
                    r = self.baseline.correct(r)
                values = local_values(r, self.full_observation)
            except ValueError as exc:
                self.get_logger().debug(f"raw manoeuvre {r.manoeuvre_id} not usable for the "
                                        f"full-signal local stage: {exc}")
                continue
            with self._raw_cv:
                self._raw[int(r.manoeuvre_id)] = values
                while len(self._raw) > MAX_RAW:
                    self._raw.pop(next(iter(self._raw)))
                self._raw_cv.notify_all()

    def _raw_for(self, rows: tuple[int, ...], timeout_s: float) -> np.ndarray | None:
        """The full-signal values of ``rows`` (one row each), waiting up to ``timeout_s`` for
        them to complete; None when some did not."""
        deadline = time.monotonic() + timeout_s
        with self._raw_cv:
            while not all(r in self._raw for r in rows):
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._raw_cv.wait(min(left, 0.1))
            return np.array([self._raw[r] for r in rows])

    def _publish(self, manoeuvre_id: int, result: Any) -> None:
        msg = self._estimate_type()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.manoeuvre_id = int(manoeuvre_id)
        msg.names = [str(n) for n in result.names]
        msg.k = [float(v) for v in result.k]
        msg.discrepancy = float(result.discrepancy)
        msg.method = str(result.method).upper()
        evaluations = [int(v) for v in result.evaluations]
        if evaluations:  # the local stage's runs are HF evaluations too
            evaluations[-1] += int(getattr(result, "local_evaluations", 0) or 0)
        msg.evaluations = evaluations
        msg.model_cost_s = float(result.model_cost_s)
        msg.elapsed_s = float(result.elapsed_s)
        msg.converged = bool(result.converged)
        for key in ("k_std", "k_low", "k_high"):
            v = getattr(result, key, None)
            setattr(msg, key, [] if v is None else [float(x) for x in v])
        adequacy = getattr(result, "adequacy", None) or {}
        msg.adequacy = _finite_or_nan(adequacy.get("chi2_ratio"))
        msg.adequacy_p_value = _finite_or_nan(adequacy.get("p_value"))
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
        st.add("local_stage", self.params.value("local_stage"))
        st.add("local_budget", self.params.value("local_budget"))
        # inputs as this node's participant sees the graph: a publisher discovered here is one
        # whose messages this node's subscriptions receive
        st.add("compressed_publishers", self.count_publishers(COMPRESSED))
        st.add("currents_publishers", self.count_publishers(STATOR_CURRENTS))
        st.add("local_observation_last", self.last_local_observation)
        st.add("local_fallbacks", self.local_fallbacks)
        st.add("diagnoses", self.diagnoses)
        st.add("failed", self.failed)
        st.add("inputs_rejected", self.rejected)
        st.add("skipped", self.skipped)
        st.add("busy", self._busy if self._busy is not None else "")
        if self.last_result is not None:
            r = self.last_result
            st.add("last_manoeuvre_id", self.last_manoeuvre_id)
            st.add("last_elapsed_s", f"{float(r.elapsed_s):.3f}")
            st.add("last_discrepancy", f"{float(r.discrepancy):.6g}")
            st.add("last_evaluations", list(r.evaluations))
            st.add("last_local_evaluations", getattr(r, "local_evaluations", 0))
            st.add("last_local_stop", getattr(r, "local_stop", "") or "")

    def _diag_queue(self, st: diag.Status) -> None:
        with self._cv:
            self._log_skips()
        c = self.counters()
        depth = int(self.params.value("queue_depth"))
        fuse = int(self.params.value("fuse_manoeuvres"))
        hold = float(self.params.value("warn_hold_s"))
        recent = time.monotonic() - self._skip_t <= hold
        if recent:
            st.summary(diag.WARN, f"skipping manoeuvres: the diagnosis is slower than the "
                       f"manoeuvre rate ({c['skipped']} skipped of {c['received']} received, "
                       f"the last {c['last_skipped_id']}; queue depth {depth})")
        else:
            st.summary(diag.OK, f"{c['queued']} of {depth} waiting; {c['skipped']} skipped of "
                       f"{c['received']} received")
        st.add("policy", "newest first: a full queue skips its oldest waiting manoeuvre"
               + (f"; each diagnosis fuses the latest {fuse}" if fuse > 1 else ""))
        st.add("queue_depth", depth)
        st.add("fuse_manoeuvres", fuse)
        for key in ("received", "rejected", "diagnosed", "failed", "in_progress", "queued",
                    "skipped", "skipped_fused"):
            st.add(key, c[key])
        st.add("last_skipped_id", "" if c["last_skipped_id"] is None else c["last_skipped_id"])
        st.add("queued_ids", c["queued_ids"])
        st.add("busy_id", "" if c["busy_id"] is None else c["busy_id"])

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
        st.add("served_s", f"{m.served_s:.3f}")  # the servers' own time of it (model_client)
        st.add("mean_call_overhead_s",
               f"{m.overhead_s / m.overhead_calls:.4f}" if m.overhead_calls else "")
        for s in m.servers:
            st.add(f"requests[{s.name}]", f"{s.requests} ({s.failures} failed)")

    def fault_states(self, k: Any, k_std: Any = None, k_low: Any = None
                     ) -> list[tuple[bytes, bool]]:
        """(``/diagnostics`` level, identifiable) of each fault mode (module doc).

        With an uncertainty (``k_std``, ``k_low``) the level is that of the lower 95 % bound
        against the thresholds; a fault is not identifiable when its sd is unknown (NaN/inf)
        or its interval 2·1.96·k_std exceeds ``thresholds.max_interval_width``. Without one
        (``k_std`` empty: no local stage) the paper's rule: the point estimate ``k``.
        """
        warn = list(self.params.value("thresholds.warn"))
        err = list(self.params.value("thresholds.error"))
        width = float(self.params.value("thresholds.max_interval_width"))

        def level(v: float, w: float, e: float) -> bytes:
            return diag.ERROR if v >= e else diag.WARN if v >= w else diag.OK
        k = [float(v) for v in k]
        if k_std is None or len(k_std) == 0:
            return [(level(v, w, e), True) for v, w, e in zip(k, warn, err, strict=True)]
        sd = np.asarray(k_std, dtype=float)
        low = np.clip(np.asarray(k, float) - Z95 * sd, 0.0, 1.0) if k_low is None or \
            len(k_low) == 0 else np.asarray(k_low, dtype=float)
        out = []
        for i, (w, e) in enumerate(zip(warn, err, strict=True)):
            known = bool(np.isfinite(sd[i]) and np.isfinite(low[i]))
            identifiable = known and 2.0 * Z95 * sd[i] <= width
            out.append((level(low[i], w, e) if known else diag.OK, identifiable))
        return out

    def fault_levels(self, k: Any, k_std: Any = None, k_low: Any = None) -> list[bytes]:
        """The /diagnostics level of each fault mode (:meth:`fault_states`)."""
        return [lvl for lvl, _ in self.fault_states(k, k_std, k_low)]

    def _fault_statuses(self) -> list[diag.Status]:
        r = self.last_result
        if r is None:
            return []
        prefix = self.params.value("status_prefix")
        warn = list(self.params.value("thresholds.warn"))
        err = list(self.params.value("thresholds.error"))
        width = float(self.params.value("thresholds.max_interval_width"))
        sd = None if r.k_std is None else np.asarray(r.k_std, float)
        kk = np.asarray(r.k, float)
        low = high = None
        if sd is not None:
            low = np.clip(kk - Z95 * sd, 0.0, 1.0) if r.k_low is None else \
                np.asarray(r.k_low, float)
            high = np.clip(kk + Z95 * sd, 0.0, 1.0) if r.k_high is None else \
                np.asarray(r.k_high, float)
        states = self.fault_states(r.k, sd, low)
        out = []
        for i, (name, v, (lvl, ident), w, e) in enumerate(zip(r.names, r.k, states, warn, err,
                                                             strict=True)):
            st = self.updater.status(f"{prefix}: {name}")
            rule = f"{diag.level_name(lvl)}; WARN >= {w:g}, ERROR >= {e:g}"
            if sd is None:
                st.summary(lvl, f"k={float(v):.3f} ({rule}, point estimate: no local stage)")
            elif not np.isfinite(sd[i]) or not np.isfinite(low[i]):
                st.summary(lvl, f"k={float(v):.3f}: not identifiable (no uncertainty: the local "
                           f"stage could not measure it); {rule} on the 95 % lower bound")
            else:
                text = (f"k={float(v):.3f}, 95 % [{low[i]:.3f}, {high[i]:.3f}] ({rule} on the "
                        "lower bound)")
                if not ident:
                    text = (f"k={float(v):.3f}: not identifiable (95 % interval "
                            f"{2 * Z95 * sd[i]:.2f} wide > {width:g}); 95 % [{low[i]:.3f}, "
                            f"{high[i]:.3f}] ({rule} on the lower bound)")
                st.summary(lvl, text)
            st.add("k", f"{float(v):.6g}")
            if sd is not None:
                st.add("k_std", f"{sd[i]:.6g}")
                st.add("k_low", f"{low[i]:.6g}")
                st.add("k_high", f"{high[i]:.6g}")
            st.add("identifiable", str(bool(ident)).lower())
            st.add("manoeuvre_id", self.last_manoeuvre_id)
            st.add("discrepancy", f"{float(r.discrepancy):.6g}")
            st.add("method", str(r.method).upper())
            st.add("threshold_warn", w)
            st.add("threshold_error", e)
            out.append(st)
        return out

    def _adequacy_statuses(self) -> list[diag.Status]:
        """``"<prefix>: model adequacy"``: WARN when the local fit's χ² p-value is too small."""
        r = self.last_result
        if r is None:
            return []
        st = self.updater.status(f"{self.params.value('status_prefix')}: model adequacy")
        p_min = float(self.params.value("thresholds.adequacy_p_value"))
        a = r.adequacy or {}
        ratio, pv = _finite_or_nan(a.get("chi2_ratio")), _finite_or_nan(a.get("p_value"))
        if r.k_std is None:
            st.summary(diag.OK, "unknown: no local stage (the paper's scheme alone)")
        elif not np.isfinite(pv):
            st.summary(diag.WARN, f"unknown: the local stage could not measure the residual "
                       f"(stop: {r.local_stop})")
        elif pv < p_min:
            st.summary(diag.WARN, f"residual not explained by the noise model: chi2/nu = "
                       f"{ratio:.3g}, p = {pv:.2g} < {p_min:g} (another basin or a model "
                       "error: the intervals are not to be trusted)")
        else:
            st.summary(diag.OK, f"chi2/nu = {ratio:.3g}, p = {pv:.2g} (>= {p_min:g})")
        st.add("chi2_ratio", f"{ratio:.6g}")
        st.add("p_value", f"{pv:.6g}")
        st.add("dof", a.get("dof", ""))
        st.add("threshold_p_value", f"{p_min:g}")
        st.add("manoeuvre_id", self.last_manoeuvre_id)
        st.add("local_evaluations", getattr(r, "local_evaluations", 0))
        st.add("local_stop", getattr(r, "local_stop", "") or "")
        return [st]

    def close(self) -> None:
        """Stop the worker thread (an in-progress diagnosis is abandoned at its next call)."""
        self._stop.set()
        for m in self.models:
            m.closing = True
        with self._cv:
            self._cv.notify_all()
        self._worker.join(timeout=2.0)


def _finite_or_nan(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f if np.isfinite(f) else float("nan")


def main(args: list[str] | None = None) -> int:
    return run_node(DiagnosisNode, args,
                    executor_factory=lambda: MultiThreadedExecutor(num_threads=4))


if __name__ == "__main__":
    raise SystemExit(main())
