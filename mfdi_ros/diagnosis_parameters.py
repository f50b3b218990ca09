"""The diagnosis node's parameters: their declaration and validation, and the Diagnoser options
they give (:class:`DiagnoserSettings`).

:func:`declare_parameters` declares every parameter of the node (names, defaults, ranges and
descriptions are the node's interface; ``ros2 param describe`` shows them). The callbacks of the
parameters that act at once when changed (model time-outs, queue depth, fusion window, skip log
period) are the node's.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mfdi_core.bags.diagnosis import MEASURED_COST_BUDGET
from mfdi_core.bayes.loop import METHODS
from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.ema.simulation import FIDELITIES
from mfdi_ros.diagnosis_jobs import MAX_FUSE, MAX_QUEUE_DEPTH
from mfdi_ros.node_common import Params
from mfdi_ros.topics import MODEL_SERVICE

#: Default thresholds on k per fault mode; > 1 disables a level (k7 is a phase, not a severity).
DEFAULT_WARN = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0]
DEFAULT_ERROR = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 2.0]
#: What the local stage compares: "full" (every sample of I and the phase currents, from the
#: node's own reassembly of StatorCurrents; the map's values when the raw currents of a
#: manoeuvre did not arrive), "map" (the CompressedSignal's values), "none" (the paper's global
#: scheme alone).
LOCAL_STAGES = ("full", "map", "none")
#: Fewest HF runs a local stage can do its coarse and one fine fit in (LocalStage defaults).
MIN_LOCAL_BUDGET = 180


def check_thresholds(value: Any) -> None:
    """``ValueError`` unless ``value`` holds one finite threshold ≥ 0 per fault mode."""
    v = list(value)
    if len(v) != N_FAULTS or not all(np.isfinite(x) and x >= 0 for x in v):
        raise ValueError(f"needs {N_FAULTS} finite values >= 0, got {v}")


def check_pool(value: Any) -> None:
    """``ValueError`` unless the non-empty names are distinct service names."""
    names = [str(x) for x in value if str(x)]
    if len(set(names)) != len(names):
        raise ValueError(f"service names must be distinct, got {names}")
    if not all(x.startswith("/") or x[0].isalpha() for x in names):
        raise ValueError(f"not service names: {names}")


def check_costs(value: Any) -> None:
    """``ValueError`` unless ``[0.0]`` (measured) or one positive cost per fidelity."""
    v = [float(x) for x in value]
    if v == [0.0]:
        return
    if len(v) != len(FIDELITIES) or not all(np.isfinite(x) and x > 0 for x in v):
        raise ValueError(f"needs [0.0] (measured) or {len(FIDELITIES)} positive costs, got {v}")


def _threshold_checks(p: Params) -> tuple[Callable[[Any], None], Callable[[Any], None]]:
    """The validators of ``thresholds.warn`` and ``thresholds.error``: each also against the
    other's current value (WARN ≤ ERROR per fault mode)."""
    def check_warn(value: Any) -> None:
        check_thresholds(value)
        if p.node.has_parameter("thresholds.error"):
            err = list(p.value("thresholds.error"))
            if any(w > e for w, e in zip(value, err, strict=True)):
                raise ValueError(f"a WARN threshold exceeds its ERROR threshold {err}")

    def check_error(value: Any) -> None:
        check_thresholds(value)
        warn = list(p.value("thresholds.warn"))
        if any(w > e for w, e in zip(warn, value, strict=True)):
            raise ValueError(f"an ERROR threshold is below its WARN threshold {warn}")
    return check_warn, check_error


def _declare_inference(p: Params) -> None:
    p.declare("method", "nm-mfei", "inference method: nm-mfei, mfei or ego", choices=METHODS)
    p.declare("budget", MEASURED_COST_BUDGET,
              "global-stage budget in HF-equivalent evaluations (> 0)", float_range=(1e-3, 1e6))
    p.declare("seed", 0, "seed of the inference (initial design, optimiser)",
              int_range=(0, 2**31 - 1))
    p.declare("map_path", "", "encoding map file ('' = the packaged default map)",
              read_only=True)
    p.declare("costs", [0.0], "relative cost per evaluation of each fidelity, low to high "
              "([0.0] = measured: mean time per fault vector of earlier successful calls, "
              "or the Diagnoser's own measurement on the first diagnosis)",
              validate=check_costs)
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
              "map_path, its calibrated sensor noise and its model discrepancy (added to the "
              "local stage's noise) or, with subtract_baseline, its healthy baseline "
              "(subtracted from the raw currents, its variance added to the local stage's "
              "noise) ('' = none)", read_only=True)
    p.declare("subtract_baseline", False, "subtract the unit's healthy baseline (k = 0) from "
              "the raw currents instead of adding its model discrepancy to the noise, as mfdi "
              "diagnose --subtract-baseline (default false; set the same on the compression "
              "node)", read_only=True)


def _declare_services(p: Params, on_timeouts: Callable[[Any], None]) -> None:
    for fid in FIDELITIES:
        p.declare(f"services.{fid}", MODEL_SERVICE[fid], f"{fid.upper()} model service",
                  read_only=True)
        p.declare(f"pools.{fid}", [""], f"{fid.upper()} model service names, one per "
                  f"model_server instance; a batch is split across them (['']: only "
                  f"services.{fid})", read_only=True, validate=check_pool)
        p.declare(f"timeouts.{fid}_per_vector_s", 5.0 if fid == "lf" else 30.0,
                  f"{fid.upper()} call timeout per fault vector in a request [s]",
                  float_range=(1e-3, 3600.0), on_change=on_timeouts)
    p.declare("timeouts.base_s", 2.0, "fixed part of every model call timeout [s]",
              float_range=(0.0, 3600.0), on_change=on_timeouts)
    p.declare("timeouts.discovery_s", 1.0, "wait this long for an undiscovered service",
              float_range=(0.0, 600.0), on_change=on_timeouts)


def _declare_reporting(p: Params, on_depth: Callable[[Any], None],
                       on_fuse: Callable[[Any], None],
                       on_skip_log_period: Callable[[Any], None]) -> None:
    check_warn, check_error = _threshold_checks(p)
    p.declare("thresholds.warn", list(DEFAULT_WARN), "per fault mode: WARN when k >= value "
              "(> 1 never)", validate=check_warn)
    p.declare("thresholds.error", list(DEFAULT_ERROR), "per fault mode: ERROR when k >= "
              "value (> 1 never)", validate=check_error)
    p.declare("thresholds.max_interval_width", 0.5, "a fault whose 95 % interval "
              "(2 x 1.96 x k_std) is wider than this is reported 'not identifiable'",
              float_range=(1e-6, 100.0))
    p.declare("thresholds.adequacy_p_value", 1e-3, "'<prefix>: model adequacy' is WARN when "
              "the chi2 p-value of the local fit is below this", float_range=(0.0, 1.0))
    p.declare("fuse_manoeuvres", 1, "diagnose the latest M accepted manoeuvres together "
              "(a sliding window over one health state: joint likelihood, sd ~ 1/sqrt(M) "
              "for the reference's noise); 1 = each manoeuvre alone",
              int_range=(1, MAX_FUSE), on_change=on_fuse)
    p.declare("queue_depth", 1, "complete manoeuvres waiting for the diagnosis (FIFO); a "
              "manoeuvre arriving when the queue is full skips the oldest waiting one "
              "(counted in /diagnostics)", int_range=(1, MAX_QUEUE_DEPTH),
              on_change=on_depth)
    p.declare("skip_log_period_s", 10.0, "log skipped manoeuvres (WARN, with the running "
              "total) at most this often; every skip is logged at DEBUG",
              float_range=(0.0, 86400.0), on_change=on_skip_log_period)
    p.declare("status_prefix", "mfdi", "fault-mode status names are '<prefix>: <mode>'")
    p.declare("warn_hold_s", 10.0, "keep health WARN this long after a rejected input",
              float_range=(0.0, 86400.0))


def declare_parameters(p: Params, *, on_timeouts: Callable[[Any], None],
                       on_depth: Callable[[Any], None], on_fuse: Callable[[Any], None],
                       on_skip_log_period: Callable[[Any], None]) -> None:
    """Declare every parameter of the diagnosis node on ``p``, with the node's callbacks for
    the ones that act when changed (each gets the new value)."""
    _declare_inference(p)
    _declare_services(p, on_timeouts)
    _declare_reporting(p, on_depth, on_fuse, on_skip_log_period)


def service_names(p: Params, fidelity: str) -> list[str]:
    """The pool of service names of one fidelity (``pools.*``, else ``services.*``)."""
    pool = [str(x) for x in p.value(f"pools.{fidelity}") if str(x)]
    return pool or [str(p.value(f"services.{fidelity}"))]


@dataclass
class DiagnoserSettings:
    """What one diagnosis reads of the parameters: the Diagnoser's method, budget, seed and
    keyword options (costs, decision charging, batch size, wall-clock cap)."""

    method: str
    budget: float
    seed: int
    options: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_parameters(cls, p: Params, learned_costs: list[float | None]) -> DiagnoserSettings:
        """The settings of the next diagnosis. ``costs: [0.0]`` (measured): with
        ``charge_decisions`` the Diagnoser measures them (model plus decision time); without,
        ``learned_costs`` (each fidelity's mean time per fault vector of earlier successful
        calls, so that time-outs of a dead server do not inflate a level's cost and the
        budget) when every fidelity has one, else the Diagnoser's measurement."""
        method = str(p.value("method"))
        options: dict[str, Any] = {}
        costs = [float(c) for c in p.value("costs")]
        charge = bool(p.value("charge_decisions"))
        if charge:
            options["charge_decisions"] = True
        if not any(costs) and charge:
            costs = []
        elif not any(costs):
            costs = [float(c) for c in learned_costs] if all(learned_costs) else []
        if costs:
            options["costs"] = costs[-1:] if method == "ego" else costs
        if int(p.value("q")) > 1:
            options["q"] = int(p.value("q"))
        if float(p.value("max_wall_s")) > 0:
            options["max_wall_s"] = float(p.value("max_wall_s"))
        return cls(method, float(p.value("budget")), int(p.value("seed")), options)
