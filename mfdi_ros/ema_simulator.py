"""``ema_simulator`` node: runs the diagnostic manoeuvre on the EMA model and streams currents.

For the fault vector in the parameter ``fault`` (changeable at run time), it simulates the
diagnostic manoeuvre with the HF model (``fidelity``), cuts it into ``StatorCurrents`` chunks
(:func:`mfdi_core.bags.stream.chunk_signal`) and publishes them on ``/ema/stator_currents`` paced at
real time times ``rate_factor`` (0 = as fast as possible). A manoeuvre starts every ``period_s``
seconds (0 = only on request) or on ``~/run_manoeuvre`` (``std_srvs/Trigger``); each gets a new
``manoeuvre_id``. Simulation and publishing run in a worker thread, so the executor keeps
answering services and parameter requests meanwhile.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from std_srvs.srv import Trigger

from mfdi_core.ema.simulation import FIDELITIES
from mfdi_ros import diagnostics as diag
from mfdi_ros.managed_node import ManagedNode
from mfdi_ros.node_common import chunk_to_msg, run_node
from mfdi_ros.node_maps import unit_parameters
from mfdi_ros.topics import STATOR_CURRENTS, STATOR_CURRENTS_QOS

NODE_NAME = "mfdi_ema_simulator"
#: Base of the per-manoeuvre switching realisations (far from the model calls' numbers).
SIMULATOR_REALISATION = 700_000_000


def _check_fault(value: Any) -> None:
    from mfdi_core.ema import validate_fault_vector

    validate_fault_vector(np.asarray(list(value), dtype=float))


def _check_manoeuvre(value: Any) -> None:
    from mfdi_core.ema.manoeuvre import get_manoeuvre

    get_manoeuvre(str(value))


def first_manoeuvre_id() -> int:
    """A start id that differs between runs (tenths of a second, wrapped into uint32)."""
    return int(time.time() * 10) % (2**32 - 2**20) + 1


class EmaSimulatorNode(ManagedNode):
    """Simulate diagnostic manoeuvres and publish them as ``StatorCurrents`` chunks (managed
    node: ``configure`` loads the unit and warms the model up; ``~/run_manoeuvre`` and the
    timer exist while active; ``deactivate`` stops a manoeuvre being published, counted in
    ``stopped_on_deactivate``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), hardware_id="ema", **kwargs)
        from mfdi_msgs.msg import StatorCurrents

        self._msg_type = StatorCurrents
        p = self.params
        p.declare("fault", [0.0] * 7, "injected fault vector k (7 values in [0, 1]: friction, "
                  "backlash, short circuit A/B/C, eccentricity, eccentricity phase)",
                  validate=_check_fault)
        p.declare("manoeuvre", "default", "diagnostic manoeuvre name or key (e.g. default@1)",
                  validate=_check_manoeuvre)
        p.declare("fidelity", "hf", "model that plays the real actuator", choices=FIDELITIES)
        p.declare("unit_path", "", "EMA parameter YAML of the simulated unit ('' = the "
                  "nominal set)", read_only=True)
        self.unit_params: Any = None
        self.parameter_hash = ""
        p.declare("period_s", 0.0, "start a manoeuvre every period_s seconds; 0 = only on "
                  "~/run_manoeuvre", float_range=(0.0, 86400.0), on_change=self._reset_timer)
        p.declare("start_delay_s", 1.0, "delay before the first timed manoeuvre",
                  float_range=(0.0, 3600.0))
        p.declare("max_manoeuvres", 0, "stop the timer after this many manoeuvres (0 = no limit)",
                  int_range=(0, 2**31 - 1))
        p.declare("rate_factor", 1.0, "publishing pace: 1 = real time, 10 = ten times faster, "
                  "0 = as fast as possible", float_range=(0.0, 1000.0))
        p.declare("noise_std", 0.0, "sensor noise standard deviation on the currents [A]",
                  float_range=(0.0, 100.0))
        p.declare("seed", -1, "noise seed (-1 = fresh entropy each manoeuvre)",
                  int_range=(-1, 2**31 - 1))
        p.declare("realisation", -1, "switching realisation (mfdi_core.ema.simulate): -1 = an "
                  "independent one per manoeuvre (a real actuator never repeats the model's "
                  "switching pattern), 0 = the models' deterministic run, r >= 1 fixed",
                  int_range=(-1, 2**31 - 1))
        p.declare("chunk_size", 50, "samples per StatorCurrents message",
                  int_range=(1, 1_000_000))
        p.declare("wait_for_subscriber_s", 5.0, "wait up to this long for a subscriber before "
                  "publishing a manoeuvre", float_range=(0.0, 600.0))

        p.declare("warm_up", True, "simulate once on configure (JIT compilation) before "
                  "offering ~/run_manoeuvre", read_only=True)
        self._group = MutuallyExclusiveCallbackGroup()
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._stop = threading.Event()
        self._next_id = first_manoeuvre_id()
        self.count = 0
        self.stopped_on_deactivate = 0
        self.last: dict[str, Any] = {}
        self.last_error = ""
        self._timer = None
        self._start_timer = None

    def configure(self) -> None:
        p = self.params
        self.unit_params, self.parameter_hash = unit_parameters(str(p.value("unit_path")))
        if p.value("warm_up"):
            from mfdi_core.ema import simulate

            simulate(np.zeros(7), fidelity=p.value("fidelity"), manoeuvre=p.value("manoeuvre"),
                     params=self.unit_params)
        self._pub = self.configured_publisher(self._msg_type, STATOR_CURRENTS,
                                              STATOR_CURRENTS_QOS)
        self.updater.add("simulator", self._diag)
        self._msg_type()  # warm up the type support so the first manoeuvre is not delayed

    def activate(self) -> None:
        p = self.params
        self._stop.clear()
        self.while_active(self.create_service(Trigger, "~/run_manoeuvre", self._on_trigger,
                                              callback_group=self._group))
        self._reset_timer(p.value("period_s"), initial=True)
        self.get_logger().info(f"ready: fault={list(p.value('fault'))}, "
                               f"manoeuvre={p.value('manoeuvre')}, fidelity={p.value('fidelity')}"
                               f", unit {self.parameter_hash[:12]}")

    def deactivate(self) -> None:
        self._reset_timer(0.0)
        if self.busy:
            self.stopped_on_deactivate += 1
        self._stop_worker()

    def release(self) -> None:
        self.unit_params = None

    # -- triggering ------------------------------------------------------------------------
    def _reset_timer(self, period: float, initial: bool = False) -> None:
        if period > 0 and self.state != "active" and not initial:
            return  # a period set while inactive takes effect on activate
        for t in (self._timer, self._start_timer):
            if t is not None:
                t.cancel()
                self.destroy_timer(t)
        self._timer = self._start_timer = None
        if period <= 0:
            return
        delay = self.params.value("start_delay_s") if initial else 0.0

        def _begin() -> None:
            if self._start_timer is not None:
                self._start_timer.cancel()
            self._on_timer()
            self._timer = self.create_timer(float(period), self._on_timer, self._group)
        self._start_timer = self.create_timer(max(delay, 1e-3), _begin, self._group)

    def _on_timer(self) -> None:
        limit = int(self.params.value("max_manoeuvres"))
        if limit and self.count >= limit:
            return
        ok, text = self.start_manoeuvre()
        if not ok:
            self.get_logger().warning(f"timer: {text}")

    def _on_trigger(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self.start_manoeuvre()
        return resp

    @property
    def busy(self) -> bool:
        """True while a manoeuvre is being simulated or published."""
        return self._worker is not None and self._worker.is_alive()

    def start_manoeuvre(self) -> tuple[bool, str]:
        """Start one manoeuvre in the worker; ``(False, why)`` if one is already running."""
        with self._lock:
            if self._worker is not None and self._worker.is_alive():
                return False, "a manoeuvre is already in progress"
            mid = self._next_id
            self._next_id = self._next_id % (2**32 - 1) + 1
            self.count += 1
            self._worker = threading.Thread(target=self._run, args=(mid,), daemon=True,
                                            name=f"manoeuvre-{mid}")
            self._worker.start()
        return True, f"manoeuvre_id={mid}"

    # -- the work --------------------------------------------------------------------------
    def _run(self, mid: int) -> None:
        from mfdi_core.bags.stream import chunk_signal
        from mfdi_core.ema import get_manoeuvre, simulate

        p = self.params
        k = np.asarray(list(p.value("fault")), dtype=float)
        seed = int(p.value("seed"))
        real = int(p.value("realisation"))
        if real < 0:  # independent of every model call (those use 0 or small numbers)
            real = SIMULATOR_REALISATION + (mid % 100_000_000)
        try:
            t0 = time.monotonic()
            sim = simulate(k, fidelity=p.value("fidelity"), manoeuvre=p.value("manoeuvre"),
                           params=self.unit_params, noise_std=float(p.value("noise_std")),
                           seed=None if seed < 0 else seed + self.count, realisation=real)
            sim_s = time.monotonic() - t0
            chunks = chunk_signal(sim, int(p.value("chunk_size")), manoeuvre_id=mid,
                                  sample_rate_hz=get_manoeuvre(sim.manoeuvre).output_rate_hz,
                                  start_ns=self.get_clock().now().nanoseconds)
            self._wait_for_subscriber(float(p.value("wait_for_subscriber_s")))
            pub_s = self._publish_paced(chunks, float(p.value("rate_factor")))
        except Exception as exc:  # report, keep serving
            self.last_error = f"manoeuvre {mid} failed: {type(exc).__name__}: {exc}"
            self.get_logger().error(self.last_error)
            self.updater.force_update()
            return
        self.last_error = ""
        self.last = {"manoeuvre_id": mid, "k": k.tolist(), "realisation": real,
                     "samples": chunks[-1].total_samples,
                     "chunks": len(chunks), "simulation_s": round(sim_s, 3),
                     "publish_s": round(pub_s, 3)}
        self.get_logger().info(
            f"manoeuvre {mid} published: {len(chunks)} chunks, {chunks[-1].total_samples} "
            f"samples, k={np.round(k, 4).tolist()}, simulation {sim_s:.2f} s, "
            f"publishing {pub_s:.2f} s")

    def _wait_for_subscriber(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self._pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            if self._stop.wait(0.05):
                return
        if self._pub.get_subscription_count() == 0:
            self.get_logger().warning(f"no subscriber on {STATOR_CURRENTS}; publishing anyway")

    def _publish_paced(self, chunks: list, rate_factor: float) -> float:
        t0 = time.monotonic()
        for c in chunks:
            if self._stop.is_set() or not self.context.ok():
                break
            if rate_factor > 0:
                due = t0 + c.first_sample / c.sample_rate_hz / rate_factor
                delay = due - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    break
            self._pub.publish(chunk_to_msg(c, self._msg_type))
        return time.monotonic() - t0

    def _diag(self, st: diag.Status) -> None:
        busy = self._worker is not None and self._worker.is_alive()
        if self.last_error:
            st.summary(diag.ERROR, self.last_error)
        else:
            st.summary(diag.OK, "running a manoeuvre" if busy else "idle")
        st.add("manoeuvres", self.count)
        st.add("stopped_on_deactivate", self.stopped_on_deactivate)
        st.add("fault", list(self.params.value("fault")))
        for key, val in self.last.items():
            st.add(f"last_{key}", val)

    def _stop_worker(self) -> None:
        self._stop.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)

    def close(self) -> None:
        """Stop the worker, shut down (called by ``run_node`` before the node is destroyed)."""
        self._stop_worker()
        super().close()


def main(args: list[str] | None = None) -> int:
    return run_node(EmaSimulatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
