"""A clean stop is clean: every node exits 0 on SIGINT/SIGTERM and logs no ``FATAL``.

``make demo`` once ended with ``[mfdi_compression] [FATAL] RCLError: failed to initialize wait
set: the given context is not valid`` and exit code 1: rclpy's signal handler shuts the
context down from its own thread while the executor builds its next wait set. The first test
provokes exactly that error on purpose (an executor that shuts the context down and then spins
once); the others stop real node processes, in a graph and one by one, several times over.
"""
from __future__ import annotations

import os
import queue
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from mfdi_ros import launcher

#: The nodes stopped in the graph test: single- and multi-threaded executors, timers, a map.
GRAPH = """\
params_file: ''
nodes:
  - {name: mfdi_model_lf, executable: model_server, parameters: {fidelity: lf}}
  - {name: mfdi_diagnosis, executable: diagnosis}
  - {name: mfdi_compression, executable: compression}
  - {name: mfdi_fault_monitor, executable: fault_monitor}
"""
ROUNDS = 3
#: cap on a stop's events (the answer, the process's end); a busy machine only makes them later
STOP_WITHIN_S = 60.0
#: cap on the batched kernel's first use in a server (a compilation on a cold numba cache)
LOAD_WITHIN_S = 600.0

_RACE = textwrap.dedent("""
    import sys
    import rclpy
    from rclpy.executors import {executor}
    from rclpy.node import Node
    from mfdi_ros.node_common import run_node

    class Racing({executor}):
        def spin(self):
            # what the signal-handler thread does between the executor's ok() check and its
            # next wait set: the wait set then fails with "the given context is not valid"
            rclpy.shutdown(context=self.context)
            self.spin_once()

    def node():
        n = Node("racer")
        n.create_timer(0.01, lambda: None)
        return n

    sys.exit(run_node(node, [], executor_factory=Racing))
""")


def _ended_badly(code: int | None, text: str) -> bool:
    return code != 0 or "FATAL" in text or "Traceback" in text


def _cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (Linux ``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.parametrize("executor", ["SingleThreadedExecutor", "MultiThreadedExecutor"])
def test_context_shut_down_under_the_executor_is_a_clean_stop(executor, ros_env):
    proc = subprocess.run([sys.executable, "-c", _RACE.format(executor=executor)], env=ros_env,
                          capture_output=True, text=True, timeout=60)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text
    assert "FATAL" not in text and "Traceback" not in text, text


def test_a_real_failure_while_running_is_still_fatal(ros_env):
    script = textwrap.dedent("""
        import sys
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from mfdi_ros.node_common import run_node

        class Broken(SingleThreadedExecutor):
            def spin(self):
                raise RuntimeError("boom")

        sys.exit(run_node(lambda: Node("broken"), [], executor_factory=Broken))
    """)
    proc = subprocess.run([sys.executable, "-c", script], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 1
    assert "[FATAL] RuntimeError: boom" in proc.stderr


def _up(la: launcher.Launcher, names: set[str], timeout: float = 240.0) -> None:
    """Wait until every node in ``names`` logged its start-up line."""
    seen: set[str] = set()
    la.on_line.append(lambda n, s: seen.add(n) if ("ready" in s or "serving" in s) else None)
    deadline = time.monotonic() + timeout
    while not names <= seen:
        if time.monotonic() > deadline or la.alive() != list(la.procs):
            pytest.fail(f"graph did not come up: {sorted(seen)} of {sorted(names)}; "
                        + "; ".join(f"{n}: {list(p.lines)[-3:]}" for n, p in la.procs.items()))
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_before_rclpy_is_up_stops_the_process(ros_env, sig):
    """Before ``rclpy.init`` nothing shuts a context down: the first signal itself stops."""
    script = textwrap.dedent(f"""
        import os, sys, time
        from mfdi_ros.node_common import StopSignals
        StopSignals().install()
        try:
            os.kill(os.getpid(), {int(sig)})
            time.sleep(10)
        except KeyboardInterrupt:
            print("stopped", flush=True)
            sys.exit(0)
        sys.exit(3)
    """)
    proc = subprocess.run([sys.executable, "-c", script], env=ros_env, capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 0 and proc.stdout.strip() == "stopped", proc


def test_a_second_signal_cuts_a_hanging_clean_up_short(ros_env):
    """SIGINT stops the node; if its clean-up then hangs, the launcher's SIGTERM ends it
    (exit 0, at once) instead of leaving it to SIGKILL. (A clean-up hung inside C code is
    beyond any Python handler: SIGKILL stays the launcher's last resort.)"""
    script = textwrap.dedent("""
        import sys, time
        from rclpy.node import Node
        from mfdi_ros.node_common import run_node

        class Stuck(Node):
            def close(self):
                print("closing", flush=True)
                while True:  # a clean-up that never ends, in Python code
                    time.sleep(0.05)

        def node():
            n = Stuck("stuck")
            n.timer = n.create_timer(0.01, lambda: print("ready", flush=True)
                                     or n.timer.cancel())  # once, when it spins
            return n

        sys.exit(run_node(node, []))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], env=ros_env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()

    def next_line() -> str:
        try:
            return lines.get(timeout=30).strip()
        except queue.Empty:
            return "(nothing within 30 s)"
    try:
        assert next_line() == "ready"
        proc.send_signal(signal.SIGINT)
        assert next_line() == "closing"  # the first signal stopped it
        time.sleep(0.5)
        assert proc.poll() is None  # ... and the clean-up hangs
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    rest = "\n".join(lines.queue)
    assert proc.returncode == 0 and took < 3.0, (proc.returncode, took, rest)
    assert "FATAL" not in rest and "Traceback" not in rest, rest


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_graph_stops_cleanly_every_time(tmp_path, ros_env, sig):
    path = tmp_path / "g.yaml"
    path.write_text(GRAPH)
    graph = launcher.load_graph(path)
    rng = random.Random(0)
    for rnd in range(ROUNDS):
        la = launcher.Launcher(graph, env=ros_env, output=None)
        la.start()
        try:
            _up(la, {n.name for n in graph.nodes})
            time.sleep(rng.uniform(0.0, 1.5))  # stop at a different point of the timers
            for p in la.procs.values():  # all at once, as the launcher's stop() does
                p.popen.send_signal(sig)
            for p in la.procs.values():  # one signal each: a second one is another story
                try:
                    p.popen.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    pass
        finally:
            codes = la.stop(timeout_s=15)  # a safety net: nothing should be left running
        for name, p in la.procs.items():
            text = "\n".join(p.lines)
            assert not _ended_badly(codes[name], text), (
                f"round {rnd}, {signal.Signals(sig).name}: {name} exited {codes[name]}:\n{text}")


def test_bag_record_stops_cleanly_on_sigint(tmp_path, ros_env):
    for rnd in range(ROUNDS):
        out = tmp_path / f"bag{rnd}"
        proc = subprocess.Popen([sys.executable, "-m", "mfdi_ros.bag_record", str(out)],
                                env=ros_env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            lines = []
            while not any("recording to" in x for x in lines) and proc.poll() is None:
                lines.append(proc.stdout.readline())
            time.sleep(0.2 + 0.3 * rnd)
            proc.send_signal(signal.SIGINT)
            rest, _ = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
        text = "".join(lines) + rest
        # nothing was published: exit 2 ("nothing recorded"), but no traceback or FATAL
        assert proc.returncode == 2 and "nothing recorded" in text, text
        assert "FATAL" not in text and "Traceback" not in text, text


def test_model_server_stops_in_the_middle_of_a_long_request(ros_env, peer_context):
    """SIGINT while an HF server works through a long batch (2400 runs: about 30 s even with
    the batched kernel on an idle machine, checked between lock-step groups): it
    abandons the batch between two runs, answers the request as refused, and exits 0 within
    seconds. The stop reaches the node as a context shutdown, not as a KeyboardInterrupt
    raised wherever the main thread happens to be (inside the model's kernel, or inside
    rclpy's executor: the likely reason an HF server once never exited in CI).

    Events, not delays: a first request of one lock-step group is answered before (the batched
    kernel loaded, or compiled on a cold cache: the node's warm-up runs one row, the scalar
    kernel), and the stop is sent once the server has spent a CPU second on the long batch (it
    is inside it, however busy the machine)."""
    import numpy as np
    import rclpy
    from mfdi_msgs.srv import EvaluateModel
    from rclpy.executors import SingleThreadedExecutor

    from mfdi_core.ema.kernels_batch import LANES
    from mfdi_ros.topics import MODEL_SERVICE, SERVICE_QOS

    graph = launcher.GraphSpec(nodes=[launcher.NodeSpec("mfdi_model_hf", "model_server",
                                                        {"fidelity": "hf", "max_batch": 2400})])
    la = launcher.Launcher(graph, env=ros_env, output=None)
    node = rclpy.create_node("long_request_client", context=peer_context)
    client = node.create_client(EvaluateModel, MODEL_SERVICE["hf"], qos_profile=SERVICE_QOS)
    ex = SingleThreadedExecutor(context=peer_context)
    ex.add_node(node)
    la.start()
    try:
        _up(la, {"mfdi_model_hf"})
        assert client.wait_for_service(timeout_sec=STOP_WITHIN_S)
        group = EvaluateModel.Request()
        group.k = np.zeros((LANES, 7)).ravel().tolist()
        warm = client.call_async(group)
        ex.spin_until_future_complete(warm, timeout_sec=LOAD_WITHIN_S)
        assert warm.done() and warm.result().success, "the first group was not answered"
        proc = la.procs["mfdi_model_hf"].popen
        req = EvaluateModel.Request()
        K = np.zeros((2400, 7))
        K[:, 0] = np.linspace(0.0, 0.5, 2400)
        req.k = K.ravel().tolist()
        cpu0 = _cpu_s(proc.pid)
        fut = client.call_async(req)
        deadline = time.monotonic() + LOAD_WITHIN_S
        while not fut.done() and _cpu_s(proc.pid) - cpu0 < 1.0 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert _cpu_s(proc.pid) - cpu0 >= 1.0, "the server did not start on the long batch"
        assert not fut.done(), "the batch ended before the stop: make it longer"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        # events with a generous cap: the answer, then the process's end (the behaviour is
        # checked below by the answer's text: abandoned part-way, not finished)
        ex.spin_until_future_complete(fut, timeout_sec=STOP_WITHIN_S)
        try:
            proc.wait(timeout=max(0.1, STOP_WITHIN_S - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            pass
        stopped_after = time.monotonic() - t0
    finally:
        codes = la.stop(timeout_s=5)
        ex.shutdown()
        node.destroy_node()
    text = "\n".join(la.procs["mfdi_model_hf"].lines)
    assert stopped_after < STOP_WITHIN_S, \
        f"still running {stopped_after:.1f} s after SIGINT:\n{text}"
    assert not _ended_badly(codes["mfdi_model_hf"], text), text
    # the request was answered: refused, with the reason, not left without a response
    assert fut.done() and not fut.result().success
    assert "the server is stopping: request abandoned after" in fut.result().message, text
    done = int(fut.result().message.split("abandoned after ")[1].split(" of ")[0])
    assert done < K.shape[0], fut.result().message
    assert "model evaluation failed" not in text, text  # no exception inside the model
