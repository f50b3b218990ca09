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
through the one manoeuvre intake, :mod:`mfdi_ros.raw_currents`, and asks the HF servers for
``map_id`` ``full:current+phase_a+phase_b``), or the map's values (``map``; also a ``full``
diagnosis whose raw currents did not complete within the intake's time-out, ``RAW_TIMEOUT_S``:
logged, counted in ``local_fallbacks``). It gives every fault a standard deviation and a 95 %
interval and the fit its adequacy (χ²/ν and p-value), published in ``FaultEstimate``. The
fault-mode levels then come from the interval (:mod:`mfdi_core.fdi.alarm`): WARN / ERROR when
the *lower* 95 % bound reaches the threshold, so noise alone never raises an alarm; a fault
whose interval is wider than
``thresholds.max_interval_width`` (2·1.96·k_std, before clipping to [0, 1]) or whose sd is
unknown is reported "not identifiable" (level OK unless the lower bound still clears a
threshold); ``"<prefix>: model adequacy"`` is WARN when the p-value is below
``thresholds.adequacy_p_value`` (the residual is not explained by the noise model: another basin
or a model-form error). Without a local stage the levels are the paper's point-estimate rule (k
≥ threshold). The statuses are written by :mod:`mfdi_ros.diagnosis_statuses`.

A calibrated unit (``unit_path``, the YAML of ``mfdi calibrate``; give every node the same): the
node diagnoses only signals of its unit (``CompressedSignal.parameter_hash``; another one is
rejected with a WARN and counted in ``rejected_unit``), asks the model servers for it
(``EvaluateModel.parameter_hash``) and states it in ``FaultEstimate``; the map is the unit's, the
sensor noise its calibrated one, and — the policy of ``mfdi diagnose`` (docs/bench.md §4) — the
unit's model discrepancy (:class:`~mfdi_core.fdi.discrepancy.ModelDiscrepancy`, from its
healthy baseline) is added to the local stage's noise model; with ``subtract_baseline`` (as
``--subtract-baseline``; set it on the compression node too, which then subtracts the baseline
before the map) the healthy baseline (:mod:`mfdi_core.fdi.baseline`) is subtracted from the raw
currents instead, with its variance in the local stage's noise model.


Threading (docs/platform.md §4.4): the subscriptions, the service clients and the timers are in
separate callback groups on a ``MultiThreadedExecutor``; the Diagnoser runs in a worker thread,
so the executor keeps delivering service responses, parameter requests and ``/diagnostics``
while a diagnosis is in progress. Nothing about a model server is cached beyond its name and its
client: a server that is killed (even mid-request) and restarted is used again by the same
client as soon as DDS rediscovers it; ``/diagnostics`` reports ``servers_discovered`` per
fidelity.

Load beyond the diagnosis rate: manoeuvres that arrive while a diagnosis runs wait in a bounded
newest-first queue of ``queue_depth`` (default 1: only the newest waits; a full queue skips its
oldest waiting manoeuvre, never the one in progress), and with ``fuse_manoeuvres: M > 1`` each
diagnosis fuses the latest M accepted signals, so a skipped manoeuvre still enters a later
diagnosis (:mod:`mfdi_ros.diagnosis_jobs`). Every skip is counted and reported:
``"<node>: queue"`` on ``/diagnostics`` (``received``, ``rejected``, ``diagnosed``, ``failed``,
``in_progress``, ``queued``, ``skipped``, ``skipped_fused``, ``last_skipped_id``,
``queue_depth``; WARN while a skip happened within ``warn_hold_s``), a DEBUG line per skip and a
WARN line at most every ``skip_log_period_s`` with the running total. The counters always
satisfy ``received = rejected + diagnosed + failed + skipped + queued + in_progress``. Memory
stays flat: the queue, the fusion window, the record of recently skipped ids and the raw
manoeuvres are bounded, and only the latest result is kept.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor

from mfdi_core.ema.simulation import FIDELITIES
from mfdi_ros import diagnosis_statuses as statuses
from mfdi_ros.diagnosis_jobs import DiagnosisJobs, Job
from mfdi_ros.diagnosis_parameters import DiagnoserSettings, declare_parameters, service_names
from mfdi_ros.managed_node import ManagedNode
from mfdi_ros.model_client import RealisationServiceModel, ServiceModel
from mfdi_ros.node_common import run_node
from mfdi_ros.node_maps import NodeUnit, load_node_unit, unit_parameters
from mfdi_ros.raw_currents import RawCurrents
from mfdi_ros.topics import (
    COMPRESSED,
    COMPRESSED_QOS,
    FAULT_ESTIMATE,
    FAULT_ESTIMATE_QOS,
    STATOR_CURRENTS,
    STATOR_CURRENTS_QOS,
)

NODE_NAME = "mfdi_diagnosis"


class DiagnosisNode(ManagedNode):
    """``CompressedSignal`` in, ``FaultEstimate`` and ``/diagnostics`` out (managed node).

    ``configure`` loads map and unit, connects the model-service clients and starts the worker;
    ``activate`` subscribes to the compressed signals and the raw currents; ``deactivate``
    unsubscribes and skips the manoeuvres waiting in the queue (counted in ``skipped``), while
    a diagnosis in progress *finishes and is published* (counted in
    ``finished_after_deactivate``): its input was accepted while active. ``cleanup`` stops
    the worker (a diagnosis then in progress is abandoned at its next model call).
    """

    def __init__(self, encoding_map: Any = None, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        from mfdi_msgs.msg import CompressedSignal, FaultEstimate, StatorCurrents

        p = self.params
        self.jobs: Any = None
        declare_parameters(p, on_timeouts=self._set_timeouts,
                           on_depth=lambda v: self.jobs.set_depth(v),
                           on_fuse=lambda v: self.jobs.set_fuse(v),
                           on_skip_log_period=lambda v: self.jobs.set_skip_log_period(v))
        self._given_map = encoding_map
        self._types = (CompressedSignal, FaultEstimate, StatorCurrents)
        self.jobs = DiagnosisJobs(int(p.value("queue_depth")), int(p.value("fuse_manoeuvres")),
                                  float(p.value("skip_log_period_s")), log=self.get_logger())
        self.map: Any = None
        self.unit = NodeUnit(None)     # what the node took from its unit_path (configure)
        self.parameter_hash = ""
        self.local_fallbacks, self.last_local_observation = 0, ""
        self.rejected_unit = self.finished_after_deactivate = 0
        self.last_result: Any = None
        self.last_manoeuvre_id: int | None = None
        self.last_error = self.last_reject = ""
        self.last_reject_t = -1e18
        self._estimate_type = FaultEstimate
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None

    def configure(self) -> None:
        p = self.params
        _, self.parameter_hash = unit_parameters(str(p.value("unit_path")))
        self.unit = load_node_unit(p.value("map_path"), p.value("unit_path"),
                                   bool(p.value("subtract_baseline"))) \
            if self._given_map is None else NodeUnit(self._given_map)
        self.map, self.baseline = self.unit.map, self.unit.baseline
        self._connect_models()
        self.raw = RawCurrents(self.full_observation, self.baseline, log=self.get_logger())
        self._pub = self.create_publisher(self._estimate_type, FAULT_ESTIMATE,
                                          FAULT_ESTIMATE_QOS)
        self._add_statuses()
        self._stop.clear()
        self._worker = threading.Thread(target=self._work, daemon=True, name="diagnoser")
        self._worker.start()
        self._estimate_type()  # warm up
        self.get_logger().info(f"configured: map {self.map.map_id}, unit "
                               f"{self.parameter_hash[:12]}, method {p.value('method')}, "
                               f"budget {p.value('budget')}, local stage "
                               f"{p.value('local_stage')} (budget {p.value('local_budget')}), "
                               f"queue depth {p.value('queue_depth')} (full: the oldest "
                               f"waiting manoeuvre is skipped), fuse {p.value('fuse_manoeuvres')}")

    def activate(self) -> None:
        signal_type, _, chunk_type = self._types
        self.while_active(self.create_subscription(
            signal_type, COMPRESSED, self._on_signal, COMPRESSED_QOS,
            callback_group=MutuallyExclusiveCallbackGroup()))
        raw_group = MutuallyExclusiveCallbackGroup()
        self.while_active(self.create_subscription(chunk_type, STATOR_CURRENTS, self._on_chunk,
                                                   STATOR_CURRENTS_QOS, callback_group=raw_group))
        self.while_active(self.create_timer(0.5, self.raw.expire, raw_group))
        self.get_logger().info(f"ready: map {self.map.map_id}, unit {self.parameter_hash[:12]}")

    def deactivate(self) -> None:
        dropped = self.jobs.drop_waiting()
        busy = self.jobs.counters()["busy_id"]
        if busy is not None:
            self.finished_after_deactivate += 1
        self.get_logger().info(f"deactivated: {dropped} waiting manoeuvre(s) skipped"
                               + ("" if busy is None else
                                  f"; manoeuvre {busy} in progress will be published"))

    def release(self) -> None:
        self.close_worker()
        for m in getattr(self, "models", []) + [getattr(self, "full_pool", None)]:
            for srv in getattr(m, "servers", []):
                self.destroy_client(srv.client)
        if getattr(self, "_pub", None) is not None:
            self.destroy_publisher(self._pub)
            self._pub = None
        self.map = None

    def _connect_models(self) -> None:
        """The service-backed models: one pool per fidelity on the map, the HF pool again for
        the local stage (each row its own switching realisation), and the HF pool of the
        full-signal observation."""
        from mfdi_core.fdi.diagnoser import local_observation
        from mfdi_core.fdi.identifiability import value_channels

        group = ReentrantCallbackGroup()
        n_values = len(self.map.sample_indices)
        self.models = [ServiceModel(self, fid, self.service_names(fid), self.map.map_id,
                                    n_values, group) for fid in FIDELITIES]
        for m in self.models:
            m.parameter_hash = self.parameter_hash
        #: the local stage's HF model: the HF pool, each row with its switching realisation
        self.local_model = RealisationServiceModel(self.models[-1])
        #: the full-signal local stage: its observation and the HF pool serving it
        self.full_observation = local_observation("full", self.map)
        self.full_pool = ServiceModel(self, "hf", self.service_names("hf"),
                                      self.full_observation.map_id,
                                      len(value_channels(self.full_observation)), group)
        self.full_pool.parameter_hash = self.parameter_hash
        self.full_model = RealisationServiceModel(self.full_pool)
        self._set_timeouts()

    def _add_statuses(self) -> None:
        """The /diagnostics statuses (:mod:`mfdi_ros.diagnosis_statuses`)."""
        self.updater.add("health", lambda st: statuses.report_health(st, self))
        self.updater.add("queue", lambda st: statuses.report_queue(
            st, self.jobs, float(self.params.value("warn_hold_s"))))
        for m in self.models:
            self.updater.add(f"model_service_{m.fidelity}",
                             lambda st, m=m: statuses.report_model_service(st, m))
        self.updater.add_extra(lambda: statuses.fault_mode_statuses(self))
        self.updater.add_extra(lambda: statuses.adequacy_status(self))

    # -- parameters ------------------------------------------------------------------------
    def service_names(self, fidelity: str) -> list[str]:
        """The pool of service names of one fidelity (``pools.*``, else ``services.*``)."""
        return service_names(self.params, fidelity)

    def _set_timeouts(self, _value: Any = None) -> None:
        if not hasattr(self, "full_pool"):
            return
        for m in [*self.models, self.full_pool]:
            m.timeout_base_s = float(self.params.value("timeouts.base_s"))
            m.timeout_per_k_s = float(self.params.value(f"timeouts.{m.fidelity}_per_vector_s"))
            m.discovery_s = float(self.params.value("timeouts.discovery_s"))

    def _keep_raw(self, manoeuvres: list) -> None:
        """Take completed raw manoeuvres (:meth:`RawCurrents.add_manoeuvre`)."""
        for man in manoeuvres:
            self.raw.add_manoeuvre(man)

    @property
    def _raw(self) -> dict[int, np.ndarray]:
        """The kept full-signal values by manoeuvre id (:attr:`RawCurrents.values`)."""
        return self.raw.values

    def counters(self) -> dict[str, Any]:
        """A consistent snapshot of the load counters (:meth:`DiagnosisJobs.counters`)."""
        return self.jobs.counters()

    # -- input -----------------------------------------------------------------------------
    def check_signal(self, msg: Any) -> np.ndarray:
        """The values of a compatible ``CompressedSignal``; ``ValueError`` saying why not."""
        if msg.map_id != self.map.map_id:
            raise ValueError(f"foreign map_id '{msg.map_id}' (this node diagnoses with map "
                             f"'{self.map.map_id}')")
        if msg.parameter_hash and msg.parameter_hash != self.parameter_hash:
            self.rejected_unit += 1
            raise ValueError(f"another unit: parameter_hash {msg.parameter_hash[:12]} (this "
                             f"node diagnoses unit {self.parameter_hash[:12]}; give the "
                             "compression and diagnosis nodes the same unit_path)")
        expected = np.asarray(self.map.sample_indices, dtype=np.int64)
        idx = np.asarray(msg.sample_indices, dtype=np.int64)
        values = np.asarray(msg.values, dtype=np.float64)
        if idx.shape != expected.shape or not np.array_equal(idx, expected):
            raise ValueError(f"sample_indices ({idx.size}) differ from the map's x_hat "
                             f"({expected.size})")
        if values.shape != idx.shape:
            raise ValueError(f"{values.size} values for {idx.size} sample indices")
        if not np.all(np.isfinite(values)):
            raise ValueError("values contain NaN/inf")
        return values

    def _on_signal(self, msg: Any) -> None:
        try:
            values = self.check_signal(msg)
        except ValueError as exc:
            self.jobs.reject()
            self.last_reject = f"rejected CompressedSignal (manoeuvre {msg.manoeuvre_id}): {exc}"
            self.last_reject_t = time.monotonic()
            self.get_logger().warning(self.last_reject)
            self.updater.force_update()
            return
        self.jobs.put(int(msg.manoeuvre_id), values)

    def _on_chunk(self, msg: Any) -> None:
        if self.params.value("local_stage") == "full":  # only the full-signal stage uses them
            self.raw.add_message(msg)

    # -- the worker ------------------------------------------------------------------------
    def _work(self) -> None:
        while (job := self.jobs.take(self._stop)) is not None:
            self._diagnose_counted(job.manoeuvre_id, job.values, job.rows, job)

    def diagnose(self, manoeuvre_id: int, values: np.ndarray) -> Any:
        """Run one diagnosis now (in the calling thread, outside the queue), publish its
        results and count it; the result, or None when it failed (``last_error`` says why)."""
        return self._diagnose_counted(manoeuvre_id, values, (manoeuvre_id,), None)

    def _diagnose_counted(self, manoeuvre_id: int, values: np.ndarray, rows: tuple[int, ...],
                          job: Job | None) -> Any:
        """:meth:`_run`, its outcome counted once (also when it raises). The worker's ``job``
        never loses the worker to an exception (reported, then the next job); a direct call
        (``job`` None) raises it to the caller."""
        result = None
        try:
            result = self._run(manoeuvre_id, values, rows)
        except Exception as exc:
            if job is None:
                raise
            self.last_error = f"diagnosis of manoeuvre {manoeuvre_id} failed: {exc!r}"
            self.get_logger().error(self.last_error)
        finally:
            self.jobs.done(result is not None, job)
            self.updater.force_update()
        return result

    def _run(self, manoeuvre_id: int, values: np.ndarray, rows: tuple[int, ...]) -> Any:
        """One diagnosis and its publication; None when it failed (not counted here).
        ``rows``: the manoeuvre ids of ``values``' rows (a fused window, or the one)."""
        from mfdi_core.fdi import Diagnoser

        s = DiagnoserSettings.from_parameters(self.params,
                                              [m.cost_per_vector() for m in self.models])
        for m in self.models:
            m.run_failures = 0
        fused = 1 if np.ndim(values) == 1 else int(np.shape(values)[0])
        self.get_logger().info(f"diagnosing manoeuvre {manoeuvre_id} ({s.method}, budget "
                               f"{s.budget:g}" + (f", fused with the {fused - 1} before it"
                                                  if fused > 1 else "") + ")")
        t0 = time.perf_counter()
        stage, local_ref = self._local_for(manoeuvre_id, rows)
        try:
            result = Diagnoser(self.map, self.models, method=s.method, budget=s.budget,
                               seed=s.seed, local_stage=stage,
                               **s.options).diagnose(values, local_ref)
            if result.k is None or not np.all(np.isfinite(np.asarray(result.k, float))):
                raise RuntimeError(f"no successful model evaluation (stop reason: "
                                   f"{getattr(result, 'stop_reason', '?')})")
        except Exception as exc:
            self._failed(manoeuvre_id, exc)
            return None
        self.last_error = ""
        self.last_result, self.last_manoeuvre_id = result, manoeuvre_id
        self._publish(manoeuvre_id, result)
        self.get_logger().info(_result_line(manoeuvre_id, result, time.perf_counter() - t0))
        return result

    def _failed(self, manoeuvre_id: int, exc: Exception) -> None:
        reasons = "; ".join(f"{m.fidelity}: {m.last_error}" for m in self.models if m.last_error)
        self.last_error = (f"diagnosis of manoeuvre {manoeuvre_id} failed: "
                           f"{type(exc).__name__}: {exc}" + (f" ({reasons})" if reasons else ""))
        self.get_logger().error(self.last_error)

    def local_stage(self, full: bool = False) -> Any:
        """The :class:`~mfdi_core.fdi.local_stage.LocalStage` of the next diagnosis (None for
        ``local_stage: none``): on the map's values, or (``full``) on every sample of I and
        the phase currents; the HF service pool; the noise model."""
        from mfdi_core.fdi.diagnoser import value_channel_names
        from mfdi_core.fdi.identifiability import NoiseModel
        from mfdi_core.fdi.local_stage import LocalStage

        p = self.params
        if p.value("local_stage") == "none":
            return None
        model = self.full_model if full else self.local_model
        model.reset()
        unit = self.unit
        sensor = float(p.value("sensor_noise")) if unit.sensor_sd is None else unit.sensor_sd
        share = 0.0 if self.baseline is None else self.baseline.share
        observation = self.full_observation if full else self.map
        noise = NoiseModel(sensor_sd=sensor, baseline_share=share)
        if unit.discrepancy is not None:   # as in_process_local_stage (mfdi diagnose)
            noise = unit.discrepancy.noise(noise, list(dict.fromkeys(
                value_channel_names(observation))))
        return LocalStage(model=model, observation=observation, noise=noise,
                          max_evals=int(p.value("local_budget")), zero_point=unit.zero_point,
                          calibration=self._calibration_share(observation))

    def _calibration_share(self, observation: Any) -> Any:
        """The unit calibration's share in the answers' covariance (None without a unit): its
        runs at perturbed parameters are in-process, as a model server serves one parameter
        set (:mod:`mfdi_core.fdi.calibration_uncertainty`)."""
        cu = self.unit.calibration_uncertainty
        if cu is None:
            return None
        from mfdi_core.fdi.calibration_uncertainty import in_process_share

        return in_process_share(cu, self.unit.params, observation, workers=1)

    def _local_for(self, manoeuvre_id: int, rows: tuple[int, ...]
                   ) -> tuple[Any, np.ndarray | None]:
        """(local stage, its reference) of one job: the full signal when ``local_stage: full``
        and the raw currents of every row arrived, else the map's values (a fallback, counted
        in ``local_fallbacks`` and logged)."""
        kind = str(self.params.value("local_stage"))
        if kind == "full":
            raw = self.raw.values_for(rows, self._stop)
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

    def _publish(self, manoeuvre_id: int, result: Any) -> None:
        msg = self._estimate_type()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.manoeuvre_id = int(manoeuvre_id)
        msg.map_id = str(self.map.map_id)
        msg.parameter_hash = self.parameter_hash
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
        msg.adequacy = statuses.finite_or_nan(adequacy.get("chi2_ratio"))
        msg.adequacy_p_value = statuses.finite_or_nan(adequacy.get("p_value"))
        self._pub.publish(msg)

    def close_worker(self) -> None:
        """Stop the worker thread (an in-progress diagnosis is abandoned at its next call)."""
        self._stop.set()
        for m in getattr(self, "models", []):
            m.closing = True
        self.jobs.wake()
        if self._worker is not None:
            self._worker.join(timeout=2.0)
            self._worker = None

    def close(self) -> None:
        """Stop the worker, shut down (``run_node`` calls it before destroying the node)."""
        self.close_worker()
        super().close()


def _result_line(manoeuvre_id: int, result: Any, wall_s: float) -> str:
    """The log line of one published diagnosis."""
    k = np.asarray(result.k, dtype=float)
    local = "" if result.k_std is None else (
        f"k_std={np.round(np.asarray(result.k_std, float), 3).tolist()}, "
        f"chi2/nu={statuses.finite_or_nan((result.adequacy or {}).get('chi2_ratio')):.3g}, "
        f"local runs {result.local_evaluations} ({result.local_stop}), ")
    return (f"manoeuvre {manoeuvre_id}: k={np.round(k, 3).tolist()}, {local}"
            f"delta*={result.discrepancy:.4g}, evaluations={list(result.evaluations)}, "
            f"{wall_s:.1f} s")


def main(args: list[str] | None = None) -> int:
    return run_node(DiagnosisNode, args,
                    executor_factory=lambda: MultiThreadedExecutor(num_threads=4))


if __name__ == "__main__":
    raise SystemExit(main())
