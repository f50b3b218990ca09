"""The ``/diagnostics`` statuses of the diagnosis node: five reporters.

* :func:`report_health` — ``"<node>: health"``: ERROR on a failed diagnosis or when no model
  service is reachable, WARN after a rejected input (for ``warn_hold_s``) or when the last
  diagnosis had failed model calls, else OK; the node's settings and counters.
* :func:`report_queue` — ``"<node>: queue"``: the load counters of
  :class:`~mfdi_ros.diagnosis_jobs.DiagnosisJobs`, WARN while a skip happened within
  ``warn_hold_s``.
* :func:`report_model_service` — ``"<node>: model_service_<fidelity>"``: servers discovered,
  calls, failures, latencies of one :class:`~mfdi_ros.model_client.ServiceModel`.
* :func:`fault_mode_statuses` — ``"<prefix>: <fault mode>"``, one per fault mode, the level
  from :func:`mfdi_core.fdi.alarm.fault_alarms` (the interval rule after a local stage, the
  point estimate without one).
* :func:`adequacy_status` — ``"<prefix>: model adequacy"``, the level from
  :func:`mfdi_core.fdi.alarm.adequacy_level`, WARN as well when one channel (I, a phase) fails
  its own χ² test, naming it (:func:`adequacy_summary`).

The reporters read the node (its parameters, models and latest result); they change nothing.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from mfdi_core.fdi import alarm
from mfdi_ros import diagnostics as diag
from mfdi_ros.model_client import ServiceModel
from mfdi_ros.topics import COMPRESSED, STATOR_CURRENTS

#: alarm level (mfdi_core.fdi.alarm) → DiagnosticStatus level.
LEVELS = {alarm.OK: diag.OK, alarm.WARN: diag.WARN, alarm.ERROR: diag.ERROR}


def finite_or_nan(v: Any) -> float:
    """``float(v)`` when finite, else NaN (also for None and non-numbers)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f if np.isfinite(f) else float("nan")


def fault_alarms(params: Any, k: Any, k_std: Any = None, k_low: Any = None
                 ) -> list[alarm.FaultAlarm]:
    """:func:`mfdi_core.fdi.alarm.fault_alarms` with the node's ``thresholds.*`` parameters."""
    return alarm.fault_alarms(
        k, list(params.value("thresholds.warn")), list(params.value("thresholds.error")),
        max_interval_width=float(params.value("thresholds.max_interval_width")),
        k_std=k_std, k_low=k_low)


def report_health(st: diag.Status, node: Any) -> None:
    """Fill ``"<node>: health"`` from the diagnosis node ``node``."""
    p, c = node.params, node.jobs.counters()
    busy = c["busy_id"]
    recent = time.monotonic() - node.last_reject_t <= float(p.value("warn_hold_s"))
    failing = [m for m in node.models if m.run_failures]
    if node.last_error:
        st.summary(diag.ERROR, node.last_error)
    elif not any(m.available() for m in node.models) and busy is None:
        st.summary(diag.ERROR, "no model service reachable ("
                   + ", ".join(m.service_name for m in node.models) + ")")
    elif recent and node.last_reject:
        st.summary(diag.WARN, node.last_reject)
    elif failing and node.last_result is not None:
        st.summary(diag.WARN, "last diagnosis had failed model calls: " + "; ".join(
            f"{m.fidelity}: {m.run_failures} failed ({m.last_error or 'recovered'})"
            for m in failing))
    elif busy is not None:
        st.summary(diag.OK, f"diagnosing manoeuvre {busy}")
    else:
        st.summary(diag.OK, f"map {node.map.map_id} loaded; {c['diagnosed']} diagnoses")
    st.add("map_id", node.map.map_id)
    st.add("parameter_hash", node.parameter_hash)
    st.add("rejected_unit", node.rejected_unit)
    st.add("last_rejected", node.last_reject)
    st.add("finished_after_deactivate", node.finished_after_deactivate)
    for key in ("method", "budget", "local_stage", "local_budget"):
        st.add(key, p.value(key))
    # inputs as this node's participant sees the graph: a publisher discovered here is one
    # whose messages this node's subscriptions receive
    st.add("compressed_publishers", node.count_publishers(COMPRESSED))
    st.add("currents_publishers", node.count_publishers(STATOR_CURRENTS))
    st.add("local_observation_last", node.last_local_observation)
    st.add("local_fallbacks", node.local_fallbacks)
    st.add("diagnoses", c["diagnosed"])
    st.add("failed", c["failed"])
    st.add("inputs_rejected", c["rejected"])
    st.add("skipped", c["skipped"])
    st.add("busy", busy if busy is not None else "")
    r = node.last_result
    if r is not None:
        st.add("last_manoeuvre_id", node.last_manoeuvre_id)
        st.add("last_elapsed_s", f"{float(r.elapsed_s):.3f}")
        st.add("last_discrepancy", f"{float(r.discrepancy):.6g}")
        st.add("last_evaluations", list(r.evaluations))
        st.add("last_local_evaluations", getattr(r, "local_evaluations", 0))
        st.add("last_local_stop", getattr(r, "local_stop", "") or "")


def report_queue(st: diag.Status, jobs: Any, warn_hold_s: float) -> None:
    """Fill ``"<node>: queue"`` from the node's :class:`~mfdi_ros.diagnosis_jobs.DiagnosisJobs`
    (and log the skips not logged yet)."""
    jobs.log_skips()
    c = jobs.counters()
    depth, fuse = jobs.depth, jobs.fuse
    if time.monotonic() - jobs.last_skip_t <= warn_hold_s:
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


def report_model_service(st: diag.Status, m: ServiceModel) -> None:
    """Fill ``"<node>: model_service_<fidelity>"`` of one service-backed model."""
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


def _fault_text(v: float, sd: float | None, low: float, high: float, ident: bool, rule: str,
                width: float) -> str:
    if sd is None:
        return f"k={v:.3f} ({rule}, point estimate: no local stage)"
    if not np.isfinite(sd) or not np.isfinite(low):
        return (f"k={v:.3f}: not identifiable (no uncertainty: the local stage could not "
                f"measure it); {rule} on the 95 % lower bound")
    bounds = f"95 % [{low:.3f}, {high:.3f}] ({rule} on the lower bound)"
    if not ident:
        return (f"k={v:.3f}: not identifiable (95 % interval {2 * alarm.Z95 * sd:.2f} wide > "
                f"{width:g}); {bounds}")
    return f"k={v:.3f}, {bounds}"


def fault_mode_statuses(node: Any) -> list[diag.Status]:
    """``"<prefix>: <fault mode>"`` of the node's latest result (none before the first)."""
    r = node.last_result
    if r is None:
        return []
    p = node.params
    prefix = p.value("status_prefix")
    warn, err = list(p.value("thresholds.warn")), list(p.value("thresholds.error"))
    width = float(p.value("thresholds.max_interval_width"))
    sd = None if r.k_std is None else np.asarray(r.k_std, float)
    n = len(r.k)
    low = high = np.full(n, np.nan)
    if sd is not None:
        low, high = alarm.interval_95(r.k, sd, r.k_low, r.k_high)
    alarms = fault_alarms(p, r.k, sd, low if sd is not None else None)
    out = []
    for i, (name, v, a, w, e) in enumerate(zip(r.names, r.k, alarms, warn, err, strict=True)):
        st = node.updater.status(f"{prefix}: {name}")
        lvl = LEVELS[a.level]
        rule = f"{diag.level_name(lvl)}; WARN >= {w:g}, ERROR >= {e:g}"
        st.summary(lvl, _fault_text(float(v), None if sd is None else float(sd[i]),
                                    float(low[i]), float(high[i]), a.identifiable, rule, width))
        st.add("k", f"{float(v):.6g}")
        if sd is not None:
            st.add("k_std", f"{sd[i]:.6g}")
            st.add("k_low", f"{low[i]:.6g}")
            st.add("k_high", f"{high[i]:.6g}")
        st.add("identifiable", str(bool(a.identifiable)).lower())
        st.add("manoeuvre_id", node.last_manoeuvre_id)
        st.add("discrepancy", f"{float(r.discrepancy):.6g}")
        st.add("method", str(r.method).upper())
        st.add("threshold_warn", w)
        st.add("threshold_error", e)
        out.append(st)
    return out


def failing_channels(adequacy: dict[str, Any], p_min: float) -> list[str]:
    """The channels (I, each phase) whose own χ² p-value is below ``p_min``, worst first
    (:func:`mfdi_core.fdi.fit_covariance.channel_adequacy` in the result's adequacy)."""
    per = adequacy.get("channels") or {}
    bad = [(finite_or_nan(v.get("chi2_ratio")), c) for c, v in per.items()
           if not finite_or_nan(v.get("p_value")) >= p_min]
    return [c for _, c in sorted(bad, key=lambda x: -x[0] if np.isfinite(x[0]) else 0.0)]


def _channel_ratios(adequacy: dict[str, Any], names: list[str]) -> str:
    per = adequacy.get("channels") or {}
    return ", ".join(f"{c} {finite_or_nan(per[c].get('chi2_ratio')):.3g}" for c in names)


def adequacy_summary(adequacy: dict[str, Any] | None, p_min: float, local_stage_ran: bool,
                     local_stop: str | None = None) -> tuple[int, str]:
    """The alarm level and the message of the model adequacy (:func:`adequacy_status`).

    WARN when the fit's χ² p-value is below ``p_min`` (or unknown after a local stage), or
    when one channel's is: the message names the failing channels, worst first, with their
    χ²/ν, so a user sees which signal the model does not explain.
    """
    a = adequacy or {}
    ratio, pv = finite_or_nan(a.get("chi2_ratio")), finite_or_nan(a.get("p_value"))
    lvl = alarm.adequacy_level(pv, p_min, local_stage_ran=local_stage_ran)
    failing = failing_channels(a, p_min) if local_stage_ran else []
    if not local_stage_ran:
        return lvl, "unknown: no local stage (the paper's scheme alone)"
    if not np.isfinite(pv):
        return lvl, f"unknown: the local stage could not measure the residual (stop: {local_stop})"
    named = (f"; failing channel{'s' if len(failing) > 1 else ''}: "
             f"{_channel_ratios(a, failing)} (chi2/nu)") if failing else ""
    if lvl == alarm.WARN:
        return lvl, (f"residual not explained by the noise model: chi2/nu = {ratio:.3g}, p = "
                     f"{pv:.2g} < {p_min:g}{named} (another basin or a model error: the "
                     "intervals are not to be trusted)")
    if failing:
        return alarm.WARN, (f"chi2/nu = {ratio:.3g}, p = {pv:.2g} (>= {p_min:g}), but a channel "
                            f"is not explained{named}, p < {p_min:g}")
    return lvl, f"chi2/nu = {ratio:.3g}, p = {pv:.2g} (>= {p_min:g})"


def adequacy_status(node: Any) -> list[diag.Status]:
    """``"<prefix>: model adequacy"``: WARN when the local fit's χ² p-value, or one channel's,
    is too small (:func:`adequacy_summary`); the χ²/ν of each channel as values."""
    r = node.last_result
    if r is None:
        return []
    st = node.updater.status(f"{node.params.value('status_prefix')}: model adequacy")
    p_min = float(node.params.value("thresholds.adequacy_p_value"))
    a = r.adequacy or {}
    lvl, text = adequacy_summary(a, p_min, r.k_std is not None, r.local_stop)
    st.summary(LEVELS[lvl], text)
    st.add("chi2_ratio", f"{finite_or_nan(a.get('chi2_ratio')):.6g}")
    st.add("p_value", f"{finite_or_nan(a.get('p_value')):.6g}")
    st.add("dof", a.get("dof", ""))
    for c, v in (a.get("channels") or {}).items():
        st.add(f"chi2_ratio[{c}]", f"{finite_or_nan(v.get('chi2_ratio')):.6g}")
    st.add("failing_channels", ",".join(failing_channels(a, p_min)))
    st.add("threshold_p_value", f"{p_min:g}")
    st.add("manoeuvre_id", node.last_manoeuvre_id)
    st.add("local_evaluations", getattr(r, "local_evaluations", 0))
    st.add("local_stop", getattr(r, "local_stop", "") or "")
    return [st]
