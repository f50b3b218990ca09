"""The end-to-end demo behind ``make demo`` / ``mfdi demo``.

Starts the onboard graph (``config/graph.yaml``, one process per node, on a reserved ROS
domain limited to localhost) with an injected incipient fault, brings its managed nodes up
through the lifecycle (the launcher configures, then activates them all), triggers one diagnostic
manoeuvre on the simulator, waits for the ``FaultEstimate`` and the ``/diagnostics`` fault-mode
statuses, prints injected vs identified fault vectors side by side with e(k_i), δ*, model
evaluations and wall times, saves a summary PNG (and JSON), stops the graph and exits 0.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_ros import launcher as launch_mod
from mfdi_ros.arguments import add_demo_arguments, parse_fault
from mfdi_ros.probe import GraphProbe

SIM, DIAG, COMP = "mfdi_ema_simulator", "mfdi_diagnosis", "mfdi_compression"
#: The probe's intake time-out: a manoeuvre whose chunks stop this long is not plotted [s].
PROBE_TIMEOUT_S = 5.0


class _Probe(GraphProbe):
    """In-process observer of the graph (a second rclpy context on the demo's domain)."""

    def __init__(self, did: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from mfdi_msgs.msg import CompressedSignal, FaultEstimate, StatorCurrents
        from std_srvs.srv import Trigger

        from mfdi_core.bags.intake import ManoeuvreIntake, ReadyManoeuvre
        from mfdi_ros.topics import (
            COMPRESSED,
            COMPRESSED_QOS,
            DIAGNOSTICS,
            DIAGNOSTICS_QOS,
            FAULT_ESTIMATE,
            FAULT_ESTIMATE_QOS,
            STATOR_CURRENTS,
            STATOR_CURRENTS_QOS,
        )

        super().__init__("mfdi_demo_probe", did)
        self.estimates: list[Any] = []
        self.compressed: list[Any] = []
        self.status: dict[str, Any] = {}
        self.manoeuvres: list[Any] = []
        self.times: dict[str, float] = {}
        #: the one manoeuvre intake, reassembling the manoeuvres of the summary figure
        self._intake = ManoeuvreIntake(timeout_s=PROBE_TIMEOUT_S)

        def on_chunk(msg: Any) -> None:
            self.times.setdefault("first_chunk", time.monotonic())
            self.times["last_chunk"] = time.monotonic()
            self.manoeuvres += [r.manoeuvre for r in self._intake.add_message(msg)
                                if isinstance(r, ReadyManoeuvre)]

        def on_compressed(msg: Any) -> None:
            self.times.setdefault("compressed", time.monotonic())
            self.compressed.append(msg)

        def on_estimate(msg: Any) -> None:
            self.times.setdefault("estimate", time.monotonic())
            self.estimates.append(msg)

        def on_diag(msg: Any) -> None:
            for st in msg.status:
                self.status[st.name] = st

        n = self.node
        n.create_subscription(StatorCurrents, STATOR_CURRENTS, on_chunk, STATOR_CURRENTS_QOS)
        n.create_subscription(CompressedSignal, COMPRESSED, on_compressed, COMPRESSED_QOS)
        n.create_subscription(FaultEstimate, FAULT_ESTIMATE, on_estimate, FAULT_ESTIMATE_QOS)
        n.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diag, DIAGNOSTICS_QOS)
        self.trigger = n.create_client(Trigger, f"/{SIM}/run_manoeuvre")
        self.start()

    def level(self, name: str) -> bytes | None:
        st = self.status.get(name)
        return None if st is None else st.level

    def value(self, name: str, key: str) -> str | None:
        st = self.status.get(name)
        return None if st is None else {kv.key: kv.value for kv in st.values}.get(key)

    def inputs_seen(self) -> bool:
        """The diagnosis node has discovered the publishers of its inputs (a manoeuvre
        published before that would not reach it)."""
        return all(int(self.value(f"{DIAG}: health", key) or 0) >= 1
                   for key in ("compressed_publishers", "currents_publishers"))


def _wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)


def _table(names: list[str], k_true: np.ndarray, k_hat: np.ndarray,
           levels: list[str], k_low: Any = (), k_high: Any = ()) -> list[str]:
    low = list(k_low) if len(k_low) == len(names) else [np.nan] * len(names)
    high = list(k_high) if len(k_high) == len(names) else [np.nan] * len(names)
    rows = [f"  {'fault mode':<20}{'injected':>9}{'identified':>12}{'95 % interval':>17}"
            f"{'|error|':>9}{'e(k_i) %':>10}  /diagnostics"]
    for name, t, h, lo, hi, lvl in zip(names, k_true, k_hat, low, high, levels, strict=True):
        rel = f"{abs(h - t) / t * 100:8.1f}" if t > 0 else "     n/a"
        iv = f"[{lo:.3f}, {hi:.3f}]" if np.isfinite(lo) and np.isfinite(hi) else "-"
        rows.append(f"  {name:<20}{t:9.3f}{h:12.3f}{iv:>17}{abs(h - t):9.3f}  {rel}  {lvl}")
    return rows


def _plot(path: Path, probe: _Probe, est: Any, k_true: np.ndarray, levels: list[str],
          warn: list[float], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.6))
    m = probe.manoeuvres[-1] if probe.manoeuvres else None
    if m is not None:
        t = (np.arange(m.n_samples) + 0.5) / m.sample_rate_hz
        ax1.plot(t, m.equivalent_current, lw=0.8, color="tab:blue",
                 label="measured I (StatorCurrents)")
        if probe.compressed:
            c = probe.compressed[-1]
            idx = np.asarray(c.sample_indices, dtype=int)
            ax1.plot(t[idx], np.asarray(c.values), "o", ms=4, color="tab:red",
                     label=f"informative samples x̂ ({idx.size})")
        ax1.set_xlabel("t [s]")
        ax1.set_ylabel("equivalent current I [A]")
        ax1.legend(loc="best", fontsize=8)
    ax1.set_title("diagnostic manoeuvre and its compression")
    names = list(est.names)
    x = np.arange(len(names))
    ax2.bar(x - 0.2, k_true, 0.4, label="injected k", color="tab:gray")
    colors = {"OK": "tab:green", "WARN": "tab:orange", "ERROR": "tab:red"}
    ax2.bar(x + 0.2, np.asarray(est.k), 0.4, label="identified k",
            color=[colors.get(lv, "tab:blue") for lv in levels])
    for i, w in enumerate(warn):
        if w <= 1:
            ax2.plot([i - 0.45, i + 0.45], [w, w], "--", color="tab:orange", lw=0.8)
    ax2.set_xticks(x, [n.replace("_", "\n") for n in names], fontsize=7)
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("k")
    ax2.legend(fontsize=8)
    ax2.set_title("fault vector (bar colour = /diagnostics level; dashed = WARN)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: The demo actuator's switching realisation (independent of every model call, reproducible).
DEMO_REALISATION = 700_000_001


#: global budget of the demo's fixed-cost diagnosis [HF-equivalent evaluations]
DEMO_BUDGET = 30.0


def _demo_graph(fault: np.ndarray, method: str | None, budget: float | None,
                noise: float | None, graph_path: str | None) -> launch_mod.GraphSpec:
    """The onboard graph with the demo's fault injected and its reproducible settings."""
    graph = launch_mod.load_graph(graph_path)
    graph.set_parameter(SIM, "fault", [float(v) for v in fault])
    graph.set_parameter(SIM, "period_s", 0.0)
    # a switching realisation of its own, as a real actuator, but the same on every demo run
    graph.set_parameter(SIM, "realisation", DEMO_REALISATION)
    if noise is not None:
        graph.set_parameter(SIM, "noise_std", float(noise))
    if method is not None:
        graph.set_parameter(DIAG, "method", method)
    # The demo is reproducible: fixed relative model costs (LF/HF ≈ 0.08, as measured by
    # benchmarks/models.py) instead of load-dependent measured wall times, and no wall-clock cap;
    # otherwise the node defaults (full-signal local stage of 800 HF runs). Its global budget is
    # the one fixed costs were validated with (DEMO_BUDGET): the node's 40 is for measured costs
    # with the decision time charged, where each evaluation costs more HF-equivalents.
    graph.set_parameter(DIAG, "costs", [0.08, 1.0])
    graph.set_parameter(DIAG, "max_wall_s", 0.0)
    graph.set_parameter(DIAG, "budget", float(DEMO_BUDGET if budget is None else budget))
    return graph


@dataclass
class _Run:
    """What one demo run observed: the manoeuvre, its estimate and the clock times."""

    mid: int
    est: Any
    t_start: float
    t_ready: float
    t_trigger: float
    t_done: float


def _diagnose_one(la: launch_mod.Launcher, probe: _Probe, t_start: float, timeout_s: float,
                  say: Any) -> _Run:
    """Wait for the graph, trigger one manoeuvre and wait for its estimate and statuses."""
    from std_srvs.srv import Trigger

    from mfdi_ros import diagnostics as diag

    hf, lf = f"{DIAG}: model_service_hf", f"{DIAG}: model_service_lf"
    if not la.wait_up(max(0.0, timeout_s - (time.monotonic() - t_start))):
        raise RuntimeError("the graph did not come up: " + (
            "{}: {}".format(*la.failure) if la.failure else "timed out in the lifecycle"))
    say(f"[demo] lifecycle: {len(la.states)} managed nodes configured and activated "
        f"({', '.join(sorted(set(la.states.values())))})")
    _wait(lambda: probe.level(hf) == diag.OK and probe.level(lf) == diag.OK
          and probe.trigger.service_is_ready() and probe.inputs_seen()
          and la.alive() == list(la.procs),
          min(90.0, timeout_s), "the graph to come up (model services reachable, the "
          "diagnosis node's inputs discovered)")
    t_ready = time.monotonic()
    say(f"[demo] graph up in {t_ready - t_start:.1f} s; triggering one manoeuvre")
    fut = probe.trigger.call_async(Trigger.Request())
    _wait(fut.done, 30, "the simulator to accept the manoeuvre")
    if not fut.result().success:
        raise RuntimeError(f"simulator refused: {fut.result().message}")
    mid = int(fut.result().message.split("=")[1])
    t_trigger = time.monotonic()
    remaining = timeout_s - (t_trigger - t_start)
    _wait(lambda: any(e.manoeuvre_id == mid for e in probe.estimates)
          or la.alive() != list(la.procs), remaining, "the FaultEstimate")
    if la.alive() != list(la.procs):
        raise RuntimeError("a node of the graph died")
    est = [e for e in probe.estimates if e.manoeuvre_id == mid][-1]
    names = list(est.names)
    _wait(lambda: all(probe.status.get(f"mfdi: {n}") is not None and
                      probe.status[f"mfdi: {n}"].values and
                      any(kv.key == "manoeuvre_id" and kv.value == str(mid)
                          for kv in probe.status[f"mfdi: {n}"].values)
                      for n in names), 10, "the /diagnostics fault-mode statuses")
    _wait(lambda: probe.status.get(f"{DIAG}: health") is not None and not
          probe.status[f"{DIAG}: health"].message.startswith("diagnosing"), 5,
          "the diagnosis health status")
    return _Run(mid, est, t_start, t_ready, t_trigger, time.monotonic())


def _report(run: _Run, probe: _Probe, k_true: np.ndarray, graph: launch_mod.GraphSpec,
            png: str, json_path: str) -> list[str]:
    """The demo's table and figures: print lines, the summary PNG and JSON (written here)."""
    from mfdi_ros import diagnostics as diag

    est, mid = run.est, run.mid
    names = list(est.names)
    levels = [diag.level_name(probe.status[f"mfdi: {n}"].level) for n in names]
    k_hat = np.asarray(est.k, dtype=float)
    health = probe.status.get(f"{DIAG}: health")
    tm = probe.times
    lines = ["", "=" * 78, f"mfdi demo — manoeuvre {mid}, method {est.method}", "=" * 78]
    lines += _table(names, k_true, k_hat, levels, est.k_low, est.k_high)
    ev = list(est.evaluations)
    ev_txt = ", ".join(f"{f}={v}" for f, v in zip(("LF", "HF"), ev, strict=False))
    lines += [
        "",
        f"  delta* (discrepancy at k)  {est.discrepancy:.4g}",
        f"  adequacy (chi2/nu, p)      {est.adequacy:.3g}, {est.adequacy_p_value:.2g}"
        "  (about 1 when the models explain the manoeuvre)",
        f"  model evaluations          {ev_txt}  (converged: {est.converged})",
        f"  time in model services     {est.model_cost_s:.2f} s",
        f"  diagnosis wall time        {est.elapsed_s:.2f} s",
        f"  simulate + stream (HF, real time)  "
        f"{tm.get('last_chunk', run.t_trigger) - run.t_trigger:.2f} s",
        f"  trigger -> FaultEstimate   {tm.get('estimate', run.t_done) - run.t_trigger:.2f} s",
        f"  graph start-up             {run.t_ready - run.t_start:.2f} s",
        f"  diagnosis health           {diag.level_name(health.level)}: "
        f"{health.message}" if health is not None else "",
    ]
    summary = {
        "manoeuvre_id": mid, "names": names, "injected": k_true.tolist(),
        "identified": k_hat.tolist(), "abs_error": np.abs(k_hat - k_true).tolist(),
        "e_percent": [abs(h - t) / t * 100 if t > 0 else None
                      for t, h in zip(k_true, k_hat, strict=True)],
        "levels": levels, "discrepancy": est.discrepancy, "method": est.method,
        "evaluations": ev, "converged": est.converged,
        "model_cost_s": est.model_cost_s, "elapsed_s": est.elapsed_s,
        "trigger_to_estimate_s": tm.get("estimate", run.t_done) - run.t_trigger,
        "graph_startup_s": run.t_ready - run.t_start,
    }
    warn = [float(v) for v in graph.node(DIAG).parameters.get(
        "thresholds.warn", [0.1] * 6 + [2.0])]
    title = (f"mfdi demo: injected {k_true.round(2).tolist()} | {est.method}, "
             f"δ*={est.discrepancy:.3g}, evaluations {ev_txt}, "
             f"diagnosis {est.elapsed_s:.1f} s")
    _plot(Path(png), probe, est, k_true, levels, warn, title)
    Path(json_path).parent.mkdir(parents=True, exist_ok=True)
    Path(json_path).write_text(json.dumps(summary, indent=2))
    return lines + [f"  summary figure             {png}", f"  summary JSON               "
                    f"{json_path}", "=" * 78, ""]


def run_demo(fault: list[float], method: str | None = None, budget: float | None = None,
             noise: float | None = None, timeout_s: float = 170.0,
             png: str = "results/demo_summary.png", json_path: str = "results/demo_summary.json",
             graph_path: str | None = None, out: Any = sys.stdout) -> int:
    """Run the demo; return the exit code (0 = estimate received and reported)."""
    from domain_coordinator import domain_id

    t_start = time.monotonic()
    k_true = np.asarray(fault, dtype=float)
    graph = _demo_graph(k_true, method, budget, noise, graph_path)

    def say(text: str) -> None:
        print(text, file=out, flush=True)

    with domain_id() as did:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1")
        env.pop("ROS_LOCALHOST_ONLY", None)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        say(f"mfdi demo: injected fault k = {k_true.round(3).tolist()}  (ROS domain {did}, "
            "localhost only)")
        la = launch_mod.Launcher(graph, env=env, output=out)
        probe = None
        code = 1
        try:
            la.start()
            probe = _Probe(int(did))
            run = _diagnose_one(la, probe, t_start, timeout_s, say)
            say("\n".join(_report(run, probe, k_true, graph, png, json_path)))
            code = 0
        except (TimeoutError, RuntimeError) as exc:
            say(f"[demo] FAILED: {exc}")
            code = 1
        finally:
            if probe is not None:
                probe.close()
            codes = la.stop()
            say("[demo] graph stopped (exit codes: "
                + ", ".join(f"{n}={c}" for n, c in codes.items())
                + f"); total {time.monotonic() - t_start:.1f} s")
    return code


def main_from_args(args: argparse.Namespace) -> int:
    """Run the demo with parsed :func:`mfdi_ros.arguments.add_demo_arguments` arguments."""
    return run_demo(parse_fault(args.fault), method=args.method, budget=args.budget,
                    noise=args.noise, timeout_s=args.timeout, png=args.png,
                    json_path=args.json)


def main(argv: list[str] | None = None) -> int:
    """``python -m mfdi_ros.demo [options]``: the same as ``mfdi demo [options]``."""
    ap = argparse.ArgumentParser(prog="demo", description=__doc__.splitlines()[0])
    add_demo_arguments(ap)
    return main_from_args(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
