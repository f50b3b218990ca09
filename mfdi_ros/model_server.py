"""``model_server`` node: serves one EMA model fidelity as ``mfdi_msgs/srv/EvaluateModel``.

Parameter ``fidelity`` (``lf`` | ``hf``) picks the model and the default service name
(``/mfdi/model/<fidelity>/evaluate``). A request carries ``n`` fault vectors flattened row-major
(``n × 7``) and the ``map_id`` whose informative samples x̂ the response must hold; the response
holds ``n × len(x̂)`` values. ``realisations`` (optional) gives each row its switching
realisation (:func:`mfdi_core.ema.simulate` ``realisation=r``): empty means every row is the
deterministic run r = 0 (the behaviour before the field existed), else one integer ≥ 0 per row
(the diagnosis' local stage averages independent realisations). Bad requests (length not a
multiple of 7, values outside [0, 1] or non-finite, an unknown ``map_id``, too many vectors,
realisations negative or not one per row) get ``success: false`` and a message; the
node keeps serving. Any number of instances may run, here or on other hosts; to share the load
of one fidelity, give each instance its own ``service_name`` (e.g. ``/mfdi/model/hf_1/evaluate``)
and list the names in the diagnosis node's ``pools.<fidelity>`` (instances on one name all
receive every request: redundancy, not throughput).

Besides its map, an HF server serves the *full signal* of the map's manoeuvre: a request whose
``map_id`` is ``full:<channels>`` (``mfdi_core.compression.channels.FullSignal.map_id``, e.g.
``full:current+phase_a+phase_b``) gets every sample of those channels, ``n × (channels × n
samples)`` values, simulated with the server's parameters (the diagnosis node's full-signal
local stage). Unknown channels, and full-signal requests to an LF server (its model has no
phase currents), are refused with the reason.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mfdi_core.ema.run_blocks import LANES
from mfdi_core.ema.simulation import FIDELITIES
from mfdi_ros import diagnostics as diag
from mfdi_ros.managed_node import ManagedNode
from mfdi_ros.node_common import as_array, run_node, stop_requested
from mfdi_ros.node_maps import load_node_map as load_map
from mfdi_ros.node_maps import unit_parameters
from mfdi_ros.topics import MODEL_SERVICE, SERVICE_QOS

NODE_NAME = "mfdi_model_server"


class RealisationModel:
    """The served model: ``model(K (n, 7), realisations=None) -> (n, len(x̂))``.

    A thin adapter over :class:`mfdi_core.fdi.identifiability.ObservedModel` (simulate each
    row with its own switching realisation, then the map's values); ``realisations=None`` is
    all 0, the deterministic run (the same values as ``mfdi_core.fdi.in_process_models``).
    One request is one batch, simulated in the server's process (``workers=1``): its HF rows
    run ``LANES`` at a time in lock step (the batched kernel,
    :func:`mfdi_core.ema.run_blocks.simulate_rows`). ``stopping()`` (if given) is asked before
    each group of ``HF_ROWS_PER_CHECK`` HF rows (one lock-step call, ≈ 2 scalar runs of work)
    and each ``LF_ROWS_PER_CHECK`` LF runs (≈ 70 ms): once it is true the call raises
    :class:`AbandonedRequestError`, so a server told to stop in the middle of a long batch
    (hundreds of HF runs) exits within one group instead of finishing the batch. Each row is
    its own run (each lane equals the scalar run within rounding), so the values are those of
    one call on the whole batch.
    """

    accepts_realisations = True
    #: LF runs between two stop checks (one LF run ≈ 5 ms; a call per run would add ≈ 7 %)
    LF_ROWS_PER_CHECK = 16
    #: HF rows between two stop checks: one lock-step group of the batched kernel
    HF_ROWS_PER_CHECK = LANES

    def __init__(self, encoding_map: Any, fidelity: str, params: Any = None,
                 stopping: Callable[[], bool] | None = None) -> None:
        from mfdi_core.fdi.identifiability import ObservedModel

        self.fidelity = fidelity
        self.inner = ObservedModel(encoding_map, fidelity, params=params, workers=1)
        self.stopping = stopping

    def __call__(self, K: Any, realisations: Any = None) -> np.ndarray:
        K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        r = np.zeros(K.shape[0], dtype=np.int64) if realisations is None else \
            np.asarray(realisations, dtype=np.int64)
        if self.stopping is None:
            return self.inner(K, r)
        step = self.HF_ROWS_PER_CHECK if self.fidelity == "hf" else self.LF_ROWS_PER_CHECK
        rows = []
        for i in range(0, K.shape[0], step):
            if self.stopping():
                raise AbandonedRequestError(f"the server is stopping: request abandoned after "
                                            f"{i} of {K.shape[0]} fault vectors")
            rows.append(self.inner(K[i:i + step], r[i:i + step]))
        return np.concatenate(rows)


class AbandonedRequestError(RuntimeError):
    """A request the server stopped evaluating because the node is shutting down."""


def make_model(encoding_map: Any, fidelity: str, params: Any = None,
               stopping: Callable[[], bool] | None = None) -> RealisationModel:
    """The in-process model of one fidelity, ``K (n, 7) [, realisations (n,)] -> (n, len(x̂))``,
    with the unit's ``params`` (``EMAParameters``; None = nominal); ``stopping`` as
    :class:`RealisationModel`."""
    if fidelity not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {', '.join(FIDELITIES)}, got {fidelity!r}")
    return RealisationModel(encoding_map, fidelity, params, stopping)


def check_realisations(realisations: Any, n: int) -> tuple[np.ndarray | None, str]:
    """``(None, "")`` for an empty list (all rows r = 0), ``(array of n, "")``, or a reason."""
    r = np.asarray(realisations, dtype=np.int64).ravel()
    if r.size == 0:
        return None, ""
    if r.size != n:
        return None, (f"realisations must be empty (all 0) or one per fault vector: got "
                      f"{r.size} for {n} fault vectors")
    if np.any(r < 0):
        return None, (f"realisations must be >= 0, got {int(r.min())} (row "
                      f"{int(np.argmin(r))})")
    return r, ""


def evaluate_request(model: Any, map_id: str, k: Any, request_map_id: str,
                     max_batch: int, realisations: Any = ()) -> tuple[np.ndarray, str]:
    """Check and evaluate one request; return ``(values, "")`` or ``(empty, reason)``.

    ``model(K)`` is called when no realisation is asked for (or all are 0), else
    ``model(K, realisations)``; a model without ``accepts_realisations`` refuses the latter.
    """
    from mfdi_core.ema import validate_fault_batch

    flat = np.asarray(k, dtype=np.float64)
    if flat.size == 0 or flat.size % 7:
        return np.empty(0), (f"k must hold n x 7 values (row-major), got {flat.size} values")
    if request_map_id and request_map_id != map_id:
        return np.empty(0), (f"map_id '{request_map_id}' is not served here (this server "
                             f"samples at the x_hat of map '{map_id}')")
    n = flat.size // 7
    if n > max_batch:
        return np.empty(0), f"{n} fault vectors exceed max_batch={max_batch}"
    reals, reason = check_realisations(realisations, n)
    if reason:
        return np.empty(0), reason
    try:
        K = validate_fault_batch(flat.reshape(n, 7))
    except ValueError as exc:
        return np.empty(0), f"invalid fault vector: {exc}"
    if reals is None or not np.any(reals):
        Y = np.asarray(model(K), dtype=np.float64)
    elif getattr(model, "accepts_realisations", False):
        Y = np.asarray(model(K, reals), dtype=np.float64)
    else:
        return np.empty(0), ("this server's model has no switching realisations (send an "
                             "empty realisations list)")
    if Y.ndim != 2 or Y.shape[0] != n:
        return np.empty(0), f"model returned shape {Y.shape} for {n} fault vectors"
    if not np.all(np.isfinite(Y)):
        return np.empty(0), "model returned non-finite values"
    return Y.ravel(), ""


class ModelServerNode(ManagedNode):
    """One fidelity of the EMA model behind an ``EvaluateModel`` service (managed node:
    ``configure`` loads map and unit, builds the model and warms it up; the service exists
    while active). A request stating another unit (``parameter_hash``) is refused with a WARN
    and counted (``refused_unit``), as one of another map is."""

    def __init__(self, encoding_map: Any = None, model: Any = None, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        from mfdi_msgs.srv import EvaluateModel

        self._srv_type = EvaluateModel
        p = self.params
        self.fidelity = p.declare("fidelity", "lf", "model fidelity served: lf or hf",
                                  choices=FIDELITIES, read_only=True)
        p.declare("service_name", "", "service name ('' = /mfdi/model/<fidelity>/evaluate)",
                  read_only=True)
        p.declare("map_path", "", "encoding map file ('' = the packaged default map)",
                  read_only=True)
        p.declare("unit_path", "", "EMA parameter YAML of the unit (mfdi calibrate; '' = "
                  "the nominal set); the map must have been built with the same parameters",
                  read_only=True)
        p.declare("max_batch", 512, "most fault vectors in one request",
                  int_range=(1, 100_000))
        p.declare("emulated_cost_s", 0.0, "benchmarks only: each request takes at least this "
                  "long per fault vector (emulates a costlier model; 0 = off)",
                  float_range=(0.0, 3600.0))
        p.declare("warm_up", True, "evaluate once on configure (JIT compilation) before "
                  "offering the service, so the first request is not slow", read_only=True)
        self._given_map, self._given_model = encoding_map, model
        self.map: Any = None
        self.model: Any = None
        self.unit_params: Any = None
        self.parameter_hash = ""
        self.service_name = p.value("service_name") or MODEL_SERVICE[self.fidelity]
        #: models of full-signal observations served besides the map, by their map_id
        self._full_models: dict[str, Any] = {}
        self.requests = self.failures = self.vectors = self.realisation_vectors = 0
        self.refused_unit = 0
        self.busy_s = 0.0
        self.last_error = ""
        self.last_elapsed_s = 0.0

    def configure(self) -> None:
        from mfdi_core.fdi.unit import check_map_parameters

        p = self.params
        path = str(p.value("unit_path"))
        self.map = self._given_map if self._given_map is not None \
            else load_map(p.value("map_path"))
        self.unit_params, self.parameter_hash = unit_parameters(path)
        check_map_parameters(self.map, self.unit_params, f"map {self.map.map_id}",
                             f"parameters {path}" if path else "the nominal parameters")
        self.model = self._given_model if self._given_model is not None else make_model(
            self.map, self.fidelity, self.unit_params, self.stopping)
        if p.value("warm_up"):
            t0 = time.perf_counter()
            self.model(np.zeros((1, 7)))
            self.get_logger().info(f"warm-up evaluation took {time.perf_counter() - t0:.2f} s")
        self.updater.add(f"model_{self.fidelity}", self._diag)

    def activate(self) -> None:
        self.while_active(self.create_service(self._srv_type, self.service_name,
                                              self._on_request, qos_profile=SERVICE_QOS))
        self.get_logger().info(f"serving {self.fidelity.upper()} model on {self.service_name} "
                               f"(map {self.map.map_id}, unit {self.parameter_hash[:12]})")

    def release(self) -> None:
        self.map = self.model = self.unit_params = None
        self._full_models.clear()

    def foreign_unit(self, request_hash: str) -> str:
        """Why a request of another unit is refused ('' when it is this one or unstated)."""
        if not request_hash or request_hash == self.parameter_hash:
            return ""
        self.refused_unit += 1
        return (f"parameter_hash {request_hash[:12]} is another unit (this server simulates "
                f"unit {self.parameter_hash[:12]}; give every node the same unit_path)")

    def served_model(self, request_map_id: str) -> tuple[Any, str, str]:
        """``(model, map_id, "")`` of a request's observation: the map, or a full signal of
        the map's manoeuvre (built on first use); ``(None, "", reason)`` when not served."""
        if not request_map_id.startswith("full:"):
            return self.model, self.map.map_id, ""
        from mfdi_core.compression.channels import FullSignal

        if request_map_id not in self._full_models:
            if self.fidelity != "hf":
                return None, "", (f"full-signal requests ({request_map_id}) are served by HF "
                                  f"servers only (this one serves {self.fidelity.upper()})")
            try:
                obs = FullSignal.of(self.map.manoeuvre.split("@")[0],
                                    request_map_id[len("full:"):].split("+"))
            except ValueError as exc:
                return None, "", f"map_id '{request_map_id}': {exc}"
            if obs.map_id != request_map_id:
                return None, "", (f"map_id '{request_map_id}': channels must be in the order "
                                  f"{obs.map_id}")
            self._full_models[request_map_id] = make_model(obs, self.fidelity,
                                                           self.unit_params, self.stopping)
        return self._full_models[request_map_id], request_map_id, ""

    def _on_request(self, req: Any, resp: Any) -> Any:
        t0 = time.perf_counter()
        self.requests += 1
        try:
            reason = self.foreign_unit(str(req.parameter_hash))
            model, served_id, reason = (None, "", reason) if reason else \
                self.served_model(str(req.map_id))
            if not reason:
                values, reason = evaluate_request(model, served_id, req.k, req.map_id,
                                                  int(self.params.value("max_batch")),
                                                  req.realisations)
            else:
                values = np.empty(0)
        except AbandonedRequestError as exc:  # the node is stopping: no more runs
            values, reason = np.empty(0), str(exc)
        except Exception as exc:  # a model crash is a failed request, not a dead server
            values, reason = np.empty(0), f"model evaluation failed: {type(exc).__name__}: {exc}"
        emulated = float(self.params.value("emulated_cost_s")) * (len(req.k) // 7)
        while not reason and time.perf_counter() - t0 < emulated:  # a stop cuts it short
            if self.stopping():
                reason = "the server is stopping: request abandoned"
                break
            time.sleep(max(0.0, min(0.05, emulated - (time.perf_counter() - t0))))
        resp.elapsed_s = time.perf_counter() - t0
        self.busy_s += resp.elapsed_s
        self.last_elapsed_s = resp.elapsed_s
        if reason:
            self.failures += 1
            self.last_error = reason
            resp.success, resp.message = False, reason
            self.get_logger().warning(f"request refused: {reason}")
        else:
            self.vectors += len(req.k) // 7
            self.realisation_vectors += int(np.count_nonzero(np.asarray(req.realisations)))
            resp.success, resp.message = True, ""
            resp.values = as_array("d", values)
        return resp

    def stopping(self) -> bool:
        """True once this node's context is shut down (SIGINT/SIGTERM): evaluate no more."""
        return stop_requested(self.context)

    def _diag(self, st: diag.Status) -> None:
        st.summary(diag.OK, f"serving {self.service_name}")
        if self.last_error:
            st.summary(diag.OK, f"serving {self.service_name}; last refused request: "
                       f"{self.last_error}")
        st.add("fidelity", self.fidelity)
        st.add("map_id", self.map.map_id)
        st.add("requests", self.requests)
        st.add("refused", self.failures)
        st.add("parameter_hash", self.parameter_hash)
        st.add("refused_unit", self.refused_unit)
        st.add("fault_vectors", self.vectors)
        st.add("realisation_vectors", self.realisation_vectors)
        st.add("busy_s", f"{self.busy_s:.3f}")
        st.add("last_elapsed_s", f"{self.last_elapsed_s:.4f}")


def main(args: list[str] | None = None) -> int:
    return run_node(ModelServerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
