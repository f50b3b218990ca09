"""The model-pool service client: a model callable backed by ``EvaluateModel`` servers.

:class:`ServiceModel` is what the ``diagnosis`` node hands to :class:`mfdi_core.fdi.Diagnoser`
as one fidelity's model: ``K (n, 7) -> (n, len(x̂))``, evaluated by a *pool* of model_server
instances, each under its own service name. A batch is split across the servers discovered
now and evaluated concurrently; a failed server's share is retried on another one; rows no
server could evaluate come back as NaN, and :class:`ModelUnavailableError` is raised when
nothing could be evaluated (absent service, time-out, ``success: false``). The client keeps
per-pool and per-server counters that the node reports on ``/diagnostics``.

:class:`RealisationServiceModel` is the same pool as the local stage's HF model
(:data:`mfdi_core.fdi.local_stage.RealisationModel`): ``model(K (n, 7), realisations (n,))``,
each row simulated by the server with its own switching realisation (request field
``realisations``). Its failure handling is the client's (split, retry on another server, NaN
rows for what no server could evaluate), except that it never raises for an unavailable pool:
the local stage's contract is NaN rows for failed runs, and a raise would lose the global
stage's estimate. After ``give_up_after`` consecutive calls with no row evaluated it stops
sending for the rest of the diagnosis (NaN at once; :meth:`RealisationServiceModel.reset`
starts the next diagnosis afresh).

The calls block the calling thread (the node's diagnosis worker) while the executor delivers
the responses: the clients must be in a reentrant callback group of a multi-threaded executor.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from rclpy.node import Node

from mfdi_ros.node_common import as_array
from mfdi_ros.topics import SERVICE_QOS


class ModelUnavailableError(RuntimeError):
    """A model service could not be used (absent, timed out, refused the request)."""


class _Server:
    """One ``EvaluateModel`` server of a pool: its client and its request counters."""

    def __init__(self, node: Node, srv_type: Any, name: str, callback_group: Any) -> None:
        self.name = name
        self.client = node.create_client(srv_type, name, qos_profile=SERVICE_QOS,
                                         callback_group=callback_group)
        self.requests = self.failures = self.vectors = 0
        self.last_error = ""

    def ready(self) -> bool:
        return self.client.service_is_ready()


class ServiceModel:
    """A model callable ``K (n, 7) -> (n, len(x̂))`` backed by one or more ``EvaluateModel``
    servers of one fidelity (a *pool* of service names, one per server instance).

    A batch of ``n`` fault vectors is split into contiguous shares over the servers that are
    discovered (``service_is_ready``), sent concurrently (``call_async`` on each) and gathered
    with a deadline of ``timeout_base_s + timeout_per_k_s * share`` per share. A share whose
    server times out, refuses it or returns a malformed response is sent again, to another
    server of the pool that has not failed during this call; rows no server could evaluate
    come back as NaN (the Diagnoser records them as failed evaluations). When every row fails,
    :class:`ModelUnavailableError` is raised with the reason.

    Clients are created once and kept: a server that is killed (even mid-request) and
    restarted under the same name is matched again by the same client as soon as DDS
    discovers it (measured: ~1-2 s after its start, once the dead participant has expired).

    Where a call's time goes: ``served_s`` sums the servers' own time of every share used
    (``EvaluateModel`` ``elapsed_s``), and a call's *overhead* is its latency minus its longest
    share's server time (the shares run concurrently, so the call waits for that one): the
    request and response transport, serialisation and the client's wait. ``last_overhead_s``
    is the last call's, ``overhead_s`` / ``overhead_calls`` the sum and count over the calls
    that got at least one share served.
    """

    def __init__(self, node: Node, fidelity: str, service_names: str | list[str],
                 map_id: str, n_values: int, callback_group: Any, timeout_base_s: float = 2.0,
                 timeout_per_k_s: float = 5.0, discovery_s: float = 1.0) -> None:
        from mfdi_msgs.srv import EvaluateModel

        names = [service_names] if isinstance(service_names, str) else list(service_names)
        if not names or len(set(names)) != len(names) or not all(names):
            raise ValueError(f"{fidelity}: need distinct, non-empty service names, got {names}")
        self.node, self.fidelity = node, fidelity
        self.service_name = ", ".join(names)
        self.map_id, self.n_values = map_id, int(n_values)
        #: the caller's unit, sent with every request ('' = any; a server of another unit
        #: refuses the request)
        self.parameter_hash = ""
        self.timeout_base_s, self.timeout_per_k_s = timeout_base_s, timeout_per_k_s
        self.discovery_s = discovery_s
        self._req_type = EvaluateModel.Request
        self.servers = [_Server(node, EvaluateModel, n, callback_group) for n in names]
        self._next = 0  # rotates the first server of each call (single vectors spread out)
        self._done = threading.Condition()
        self.calls = self.failures = self.vectors = 0
        self.total_s = 0.0
        self.last_latency_s = 0.0
        self.last_error = ""
        self.last_ok_t = -1.0
        self.run_failures = 0  # failures during the current diagnosis
        self.closing = False
        self.ok_s = 0.0  # wall time of successful calls, and their fault vectors
        self.ok_vectors = 0
        self.served_s = 0.0  # the servers' own time of the shares used (class doc)
        self.last_overhead_s = 0.0
        self.overhead_s = 0.0
        self.overhead_calls = 0

    def cost_per_vector(self) -> float | None:
        """Mean wall time per fault vector of the successful calls so far (None: no data)."""
        return self.ok_s / self.ok_vectors if self.ok_vectors else None

    def ready_servers(self) -> list[_Server]:
        """The servers of the pool discovered now."""
        return [s for s in self.servers if s.ready()]

    def available(self) -> bool:
        return any(s.ready() for s in self.servers)

    def __call__(self, K: Any, realisations: Any = None) -> np.ndarray:
        """Evaluate ``K``; ``realisations`` (one integer >= 0 per row; None = all 0) is sent
        in the request for the server to simulate each row with its switching realisation."""
        K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        n = K.shape[0]
        reals = None
        if realisations is not None:
            reals = np.asarray(realisations, dtype=np.int64).ravel()
            if reals.size != n:
                raise ValueError(f"{reals.size} realisations for {n} fault vectors")
        self.calls += 1
        t0 = time.perf_counter()
        served: list[float] = []  # the servers' time of each share used by this call
        try:
            Y, errors = self._call(K, reals, served)
        except Exception as exc:
            self.failures += 1
            self.run_failures += 1
            self.last_error = str(exc)
            if not (self.closing or not self.node.context.ok()):  # no log flood at shutdown
                self.node.get_logger().warning(f"{self.fidelity.upper()} model: {exc}")
            raise
        finally:
            self.last_latency_s = time.perf_counter() - t0
            self.total_s += self.last_latency_s
            if served:
                self.served_s += sum(served)
                self.last_overhead_s = max(0.0, self.last_latency_s - max(served))
                self.overhead_s += self.last_overhead_s
                self.overhead_calls += 1
        n_ok = int(np.sum(np.all(np.isfinite(Y), axis=1)))
        self.vectors += n_ok
        if errors and n_ok == n:
            self.node.get_logger().warning(f"{self.fidelity.upper()} model: served by another "
                                           f"server after: {'; '.join(errors)}")
        if n_ok < n:
            self.failures += 1
            self.run_failures += 1
            self.last_error = f"{n - n_ok} of {n} fault vectors failed: " + "; ".join(errors)
            self.node.get_logger().warning(f"{self.fidelity.upper()} model: {self.last_error}")
        else:
            self.ok_s += self.last_latency_s
            self.ok_vectors += n
            self.last_error = ""
        self.last_ok_t = time.monotonic()
        return Y

    def _wait_ready(self) -> list[_Server]:
        deadline = time.monotonic() + self.discovery_s
        ready = self.ready_servers()
        while not ready and time.monotonic() < deadline and self.node.context.ok() \
                and not self.closing:
            with self._done:  # woken by nothing: a bounded poll of the graph
                self._done.wait(0.05)
            ready = self.ready_servers()
        return ready

    def _call(self, K: np.ndarray, reals: np.ndarray | None = None,
              served: list[float] | None = None) -> tuple[np.ndarray, list[str]]:
        """Evaluate ``K`` over the pool; ``(Y with NaN rows for failures, error texts)``;
        the server time of each share used is appended to ``served``."""
        if self.closing or not self.node.context.ok():
            raise ModelUnavailableError("node is shutting down")
        n = K.shape[0]
        ready = self._wait_ready()
        if not ready:
            raise ModelUnavailableError(f"service {self.service_name} absent (no server "
                                        f"discovered within {self.discovery_s:g} s)")
        Y = np.full((n, self.n_values), np.nan)
        errors: list[str] = []
        shares = [idx for idx in np.array_split(np.arange(n), min(n, len(ready))) if idx.size]
        start = self._next % len(ready)
        self._next += 1
        healthy = ready[start:] + ready[:start]
        while shares and healthy:
            # one round: each pending share to a healthy server (round robin), concurrently
            sent = [(idx, healthy[i % len(healthy)]) for i, idx in enumerate(shares)]
            failed_servers: set[str] = set()
            shares = []
            for (idx, srv), reason in zip(sent, self._round(K, sent, Y, reals, served),
                                          strict=True):
                if reason:
                    errors.append(f"{srv.name}: {reason}")
                    failed_servers.add(srv.name)
                    shares.append(idx)
            healthy = [s for s in healthy if s.name not in failed_servers]
        if shares and not np.any(np.isfinite(Y)):
            raise ModelUnavailableError("; ".join(errors))
        return Y, errors

    def _round(self, K: np.ndarray, sent: list[tuple[np.ndarray, _Server]],
               Y: np.ndarray, reals: np.ndarray | None = None,
               served: list[float] | None = None) -> list[str]:
        """Send each share to its server at once, gather; fill ``Y``; one reason per share;
        the server time of each share stored is appended to ``served``."""
        futures = []
        for idx, srv in sent:
            req = self._req_type()
            req.k = as_array("d", K[idx].ravel())
            req.map_id = self.map_id
            req.parameter_hash = self.parameter_hash
            if reals is not None:
                req.realisations = as_array("q", reals[idx])
            srv.requests += 1
            fut = srv.client.call_async(req)
            fut.add_done_callback(self._notify)
            timeout = self.timeout_base_s + self.timeout_per_k_s * idx.size
            futures.append((fut, time.monotonic() + timeout, timeout))
        reasons = [""] * len(sent)
        pending = set(range(len(sent)))
        while pending:
            now = time.monotonic()
            stopping = self.closing or not self.node.context.ok()
            for i in sorted(pending):
                fut, deadline, timeout = futures[i]
                idx, srv = sent[i]
                if fut.done():
                    reasons[i] = self._take(fut.result(), idx, Y)
                    if not reasons[i] and served is not None:
                        served.append(float(fut.result().elapsed_s))
                elif stopping or now >= deadline:
                    srv.client.remove_pending_request(fut)
                    fut.cancel()
                    reasons[i] = ("node is shutting down" if stopping else
                                  f"timed out after {timeout:.1f} s ({idx.size} fault vectors)")
                else:
                    continue
                pending.discard(i)
                if reasons[i]:
                    srv.failures += 1
                    srv.last_error = reasons[i]
                else:
                    srv.vectors += idx.size
                    srv.last_error = ""
            if pending:
                with self._done:
                    if not any(futures[i][0].done() for i in pending):
                        self._done.wait(0.05)
        return reasons

    def _notify(self, _future: Any) -> None:
        with self._done:
            self._done.notify_all()

    def _take(self, resp: Any, idx: np.ndarray, Y: np.ndarray) -> str:
        """Store one response's rows in ``Y``; the reason it is unusable, or ``""``."""
        if resp is None:
            return "no response"
        if not resp.success:
            return f"refused: {resp.message}"
        values = np.asarray(resp.values, dtype=np.float64)
        if values.size != idx.size * self.n_values:
            return f"returned {values.size} values, expected {idx.size} x {self.n_values}"
        Y[idx] = values.reshape(idx.size, self.n_values)
        return ""


class RealisationServiceModel:
    """The local stage's HF model on a :class:`ServiceModel` pool (module doc).

    ``model(K (m, 7), realisations (m,)) -> (m, n_values)``; failed rows are NaN, never a raise
    for an unavailable pool (a raise only when the node shuts down, to end the diagnosis).
    ``model_s`` is the wall time spent in calls (the Diagnoser adds it to ``model_cost_s``).
    """

    def __init__(self, service: ServiceModel, give_up_after: int = 3) -> None:
        self.service = service
        self.give_up_after = int(give_up_after)
        self.model_s = 0.0
        self.runs = 0
        self.failed_runs = 0
        self._dead_calls = 0

    @property
    def gave_up(self) -> bool:
        """True when this diagnosis stopped sending (``give_up_after`` dead calls in a row)."""
        return self.give_up_after > 0 and self._dead_calls >= self.give_up_after

    def reset(self) -> None:
        """Start a new diagnosis: counters kept, the give-up state cleared."""
        self._dead_calls = 0

    def __call__(self, K: Any, realisations: Any) -> np.ndarray:
        K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        n = K.shape[0]
        nan = np.full((n, self.service.n_values), np.nan)
        self.runs += n
        if self.gave_up:
            self.failed_runs += n
            return nan
        t0 = time.perf_counter()
        try:
            Y = self.service(K, realisations)
        except ModelUnavailableError:
            if self.service.closing or not self.service.node.context.ok():
                raise
            Y = nan
        finally:
            self.model_s += time.perf_counter() - t0
        ok = np.all(np.isfinite(Y), axis=1)
        self.failed_runs += int(n - np.count_nonzero(ok))
        self._dead_calls = 0 if np.any(ok) else self._dead_calls + 1
        if self.gave_up:
            self.service.node.get_logger().warning(
                f"{self.service.fidelity.upper()} model: {self._dead_calls} local-stage calls "
                f"in a row failed; no more calls in this diagnosis ({self.service.last_error})")
        return Y
