"""The project's process launcher (``launch``/``launch_ros`` are not on PyPI).

``mfdi launch [config/graph.yaml]`` starts every node of the graph file as its own process
(``python -m mfdi_ros.<node> --ros-args -r __node:=<name> --params-file <file> -p ...``),
forwards each process's output line by line prefixed with ``[<node name>]``, and shuts the whole
graph down cleanly (SIGINT, then SIGTERM, then SIGKILL after timeouts) on Ctrl-C / SIGTERM or as
soon as one node exits. Children get ``PR_SET_PDEATHSIG`` so they never outlive the launcher.

The nodes are managed nodes (:mod:`mfdi_ros.managed_node`) and start ``unconfigured``; the
launcher then drives them (:mod:`mfdi_ros.lifecycle`, the standard ``lifecycle_msgs``
services): ``configure`` on every node at once, and when all are ``inactive``, ``activate`` on
every node (``target`` ``inactive`` or ``unconfigured`` stops earlier). It logs each node's
state (``[launch] mfdi_diagnosis: active``). When a node's ``configure`` fails, it logs the
node's reason and :meth:`Launcher.wait` returns that node, so ``mfdi launch`` stops the graph
and exits 1. A node started again later (:meth:`Launcher.restart_node`) is brought to the same
target on its own.

The graph file (YAML)::

    params_file: mfdi.yaml          # relative to the graph file; '' for none
    namespace: ''                   # ROS namespace for every node ('' = root)
    env: {}                         # extra environment variables for every node
    nodes:
      - {name: mfdi_model_lf, executable: model_server, parameters: {fidelity: lf}}
      - {name: mfdi_diagnosis, executable: diagnosis}

Only the bring-up imports rclpy (its client runs in its own context on the graph's domain).
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

#: Executable name (as in ``ros2 run mfdi <executable>``) → module run with ``python -m``.
EXECUTABLES: dict[str, str] = {
    "ema_simulator": "mfdi_ros.ema_simulator",
    "compression": "mfdi_ros.compression",
    "model_server": "mfdi_ros.model_server",
    "diagnosis": "mfdi_ros.diagnosis",
    "fault_monitor": "mfdi_ros.fault_monitor",
}

#: How far the launcher brings the nodes (:mod:`mfdi_ros.lifecycle` ``STATES``).
LIFECYCLE_TARGETS = ("unconfigured", "inactive", "active")

DEFAULT_GRAPH = Path(__file__).resolve().parent.parent / "config" / "graph.yaml"


@dataclass
class NodeSpec:
    """One node of the graph: process name, executable and parameter overrides."""

    name: str
    executable: str
    parameters: dict[str, Any] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)

    @property
    def module(self) -> str:
        return EXECUTABLES[self.executable]


@dataclass
class GraphSpec:
    """A launchable graph: nodes plus the shared parameter file, namespace and environment."""

    nodes: list[NodeSpec]
    params_file: Path | None = None
    namespace: str = ""
    env: dict[str, str] = field(default_factory=dict)

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"no node '{name}' in the graph (nodes: "
                       f"{', '.join(n.name for n in self.nodes)})")

    def set_parameter(self, node: str, name: str, value: Any) -> None:
        self.node(node).parameters[name] = value


def load_graph(path: str | os.PathLike | None = None) -> GraphSpec:
    """Read and check a graph file; raise ``ValueError`` saying what is wrong."""
    path = Path(path) if path else DEFAULT_GRAPH
    if not path.is_file():
        raise FileNotFoundError(f"graph file not found: {path}")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, Mapping) or not isinstance(data.get("nodes"), list):
        raise ValueError(f"{path}: expected a mapping with a 'nodes' list")
    params_file = data.get("params_file") or None
    if params_file is not None:
        params_file = (path.parent / params_file).resolve()
        if not params_file.is_file():
            raise FileNotFoundError(f"{path}: params_file not found: {params_file}")
    nodes: list[NodeSpec] = []
    for i, entry in enumerate(data["nodes"]):
        if not isinstance(entry, Mapping) or "name" not in entry or "executable" not in entry:
            raise ValueError(f"{path}: nodes[{i}] needs 'name' and 'executable'")
        if entry["executable"] not in EXECUTABLES:
            raise ValueError(f"{path}: nodes[{i}]: unknown executable '{entry['executable']}' "
                             f"(known: {', '.join(EXECUTABLES)})")
        nodes.append(NodeSpec(str(entry["name"]), str(entry["executable"]),
                              dict(entry.get("parameters") or {}),
                              {str(k): str(v) for k, v in (entry.get("env") or {}).items()}))
    names = [n.name for n in nodes]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"{path}: duplicate node names: {', '.join(sorted(dup))}")
    return GraphSpec(nodes, params_file, str(data.get("namespace") or ""),
                     {str(k): str(v) for k, v in (data.get("env") or {}).items()})


def param_arg(name: str, value: Any) -> str:
    """``name:=value`` in ROS' YAML syntax; a list mixing ints and floats becomes all floats."""
    if isinstance(value, (list, tuple)) and any(isinstance(v, float) for v in value):
        value = [float(v) for v in value]
    text = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
    if text.endswith("\n..."):
        text = text[:-4].strip()
    elif text.endswith("..."):
        text = text[:-3].strip()
    return f"{name}:={text}"


def _plain(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        value = list(value)
        if any(isinstance(v, float) for v in value):
            value = [float(v) for v in value]
    return value


def write_overrides(spec: NodeSpec, graph: GraphSpec, directory: str | os.PathLike) -> Path:
    """Write the node's parameter overrides as a params file keyed by the node's name.

    A node-specific entry is needed: ``-p name:=value`` is a wildcard override in rcl, and a
    node-specific entry of the shared params file would win over it.
    """
    key = f"/{graph.namespace.strip('/')}/{spec.name}" if graph.namespace else spec.name
    path = Path(directory) / f"{spec.name}.params.yaml"
    body = {key: {"ros__parameters": {k: _plain(v) for k, v in spec.parameters.items()}}}
    path.write_text(yaml.safe_dump(body, default_flow_style=False))
    return path


def node_command(spec: NodeSpec, graph: GraphSpec, python: str = sys.executable,
                 overrides_file: str | os.PathLike | None = None) -> list[str]:
    """The command line that runs one node.

    Per-node parameters go in ``overrides_file`` (see :func:`write_overrides`), read after the
    shared params file; without one they are passed as ``-p`` (which loses against a
    node-specific entry of the shared file).
    """
    cmd = [python, "-m", spec.module, "--ros-args", "-r", f"__node:={spec.name}"]
    if graph.namespace:
        cmd += ["-r", f"__ns:={graph.namespace}"]
    if graph.params_file is not None:
        cmd += ["--params-file", str(graph.params_file)]
    if overrides_file is not None:
        cmd += ["--params-file", str(overrides_file)]
    else:
        for k, v in spec.parameters.items():
            cmd += ["-p", param_arg(k, v)]
    return cmd


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class _Proc:
    def __init__(self, spec: NodeSpec, popen: subprocess.Popen) -> None:
        self.spec, self.popen = spec, popen
        self.lines: deque[str] = deque(maxlen=2000)
        self.reader: threading.Thread | None = None


class Launcher:
    """Start, watch and stop the processes of a :class:`GraphSpec`.

    ``on_line(node_name, line)`` callbacks see every output line (tests wait on them).
    """

    def __init__(self, graph: GraphSpec, env: Mapping[str, str] | None = None,
                 output: TextIO | None = sys.stdout, python: str = sys.executable,
                 target: str = "active", bring_up_timeout_s: float = 600.0) -> None:
        if target not in LIFECYCLE_TARGETS:
            raise ValueError(f"target must be one of {', '.join(LIFECYCLE_TARGETS)}, "
                             f"got {target!r}")
        self.graph, self.python, self.output = graph, python, output
        self.target, self.bring_up_timeout_s = target, bring_up_timeout_s
        #: each node's last known lifecycle state, and the first failed configure
        self.states: dict[str, str] = {}
        self.failure: tuple[str, str] | None = None
        self._up = threading.Event()
        self._stopping = False
        self._client: Any = None
        self._client_lock = threading.Lock()
        self.env = dict(os.environ if env is None else env)  # child envs built from os.environ
        self.env.update(graph.env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.procs: dict[str, _Proc] = {}
        self.on_line: list[Callable[[str, str], None]] = []
        self._lock = threading.Lock()
        self._stop_requested = threading.Event()
        self.exit_codes: dict[str, int | None] = {}
        self._tmp = tempfile.TemporaryDirectory(prefix="mfdi-launch-")

    # -- output ----------------------------------------------------------------------------
    def _emit(self, name: str, line: str) -> None:
        with self._lock:
            if self.output is not None:
                self.output.write(f"[{name}] {line}\n")
                self.output.flush()
        for cb in list(self.on_line):
            try:
                cb(name, line)
            except Exception:  # a callback must not kill the reader
                pass

    def log(self, text: str) -> None:
        self._emit("launch", text)

    def _read(self, proc: _Proc) -> None:
        assert proc.popen.stdout is not None
        for raw in proc.popen.stdout:
            line = raw.rstrip("\n")
            proc.lines.append(line)
            self._emit(proc.spec.name, line)

    # -- life cycle ------------------------------------------------------------------------
    def start(self) -> None:
        """Start every node (in graph order), then bring them to ``target`` in a thread."""
        for spec in self.graph.nodes:
            self._start_process(spec)
        self._bring_up_in_thread([n.name for n in self.graph.nodes], self._up)

    def start_node(self, spec: NodeSpec) -> None:
        """Start one node (also one added to the graph later, e.g. a late monitor) and bring
        it to ``target`` in a thread."""
        self._start_process(spec)
        self._bring_up_in_thread([spec.name], threading.Event())

    def _start_process(self, spec: NodeSpec) -> None:
        if spec.name in self.procs and self.procs[spec.name].popen.poll() is None:
            raise RuntimeError(f"{spec.name} is already running")
        old = self.procs.get(spec.name)
        if old is not None and old.reader is not None:
            old.reader.join(timeout=2.0)
        env = dict(self.env)
        env.update(spec.env)
        overrides = write_overrides(spec, self.graph, self._tmp.name) if spec.parameters \
            else None
        cmd = node_command(spec, self.graph, self.python, overrides)
        popen = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 text=True, bufsize=1, start_new_session=True,
                                 preexec_fn=_die_with_parent)
        proc = _Proc(spec, popen)
        proc.reader = threading.Thread(target=self._read, args=(proc,), daemon=True,
                                       name=f"out-{spec.name}")
        proc.reader.start()
        verb = "restarted" if old is not None else "started"
        self.procs[spec.name] = proc
        self.log(f"{verb} {spec.name} ({spec.executable}, pid {popen.pid})")

    # -- lifecycle ---------------------------------------------------------------------------
    def _bring_up_in_thread(self, names: list[str], done: threading.Event) -> None:
        if self.target == "unconfigured":
            done.set()
            return
        threading.Thread(target=self.bring_up, args=(names, done), daemon=True,
                         name="bring-up").start()

    def lifecycle_client(self) -> Any:
        """The launcher's :class:`~mfdi_ros.lifecycle.LifecycleClient` (made on first use)."""
        with self._client_lock:
            if self._client is None:
                from mfdi_ros.lifecycle import LifecycleClient

                self._client = LifecycleClient(env=self.env, name="mfdi_launch")
            return self._client

    def _set_state(self, name: str, state: str) -> None:
        self.states[name] = state
        self.log(f"{name}: {state}")

    def bring_up(self, names: list[str], done: threading.Event | None = None) -> bool:
        """``configure`` every named node at once, then ``activate`` them (up to ``target``);
        False (``failure`` says why) when one fails or does not come up."""
        try:
            client = self.lifecycle_client()
            for step in ("configure", "activate")[:1 + (self.target == "active")]:
                ok = self._transition_all(client, names, step)
                if not ok:
                    return False
            return True
        except Exception as exc:  # the bring-up must not die silently
            self._fail(names[0] if names else "launch", f"bring-up failed: {exc!r}")
            return False
        finally:
            if done is not None:
                done.set()

    def _transition_all(self, client: Any, names: list[str], step: str) -> bool:
        results: dict[str, tuple[bool, str]] = {}

        def one(name: str) -> None:
            proc = self.procs.get(name)

            def alive() -> bool:
                return proc is not None and proc.popen.poll() is None
            if step == "configure" and not client.wait_for(
                    name, self.bring_up_timeout_s,
                    alive=lambda: alive() and not self._stop_requested.is_set()):
                results[name] = (False, "its lifecycle services did not appear"
                                 + ("" if alive() else " (the process exited)"))
                return
            results[name] = client.transition(name, step, self.bring_up_timeout_s)

        workers = [threading.Thread(target=one, args=(n,), daemon=True) for n in names]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        for name in names:
            ok, text = results.get(name, (False, f"{step} did not finish"))
            if ok:
                self._set_state(name, text)
            elif not self._stop_requested.is_set():
                self._fail(name, text)
        return all(results.get(n, (False, ""))[0] for n in names)

    def _fail(self, name: str, reason: str) -> None:
        if self._stopping:  # a bring-up cut short by stop() is no failure of the node
            return
        if self.failure is None:
            self.failure = (name, reason)
        self.log(f"{name}: {reason}")

    def wait_up(self, timeout: float | None = None) -> bool:
        """Wait for the bring-up of :meth:`start`; True when every node reached ``target``
        (else ``failure`` says why, or the wait timed out)."""
        return self._up.wait(timeout) and self.failure is None

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.popen.poll() is None]

    def kill_node(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to one node (tests use it to simulate a crash)."""
        self.procs[name].popen.send_signal(sig)

    def restart_node(self, name: str) -> None:
        """Start a node again after it exited (its old process must be gone)."""
        self.start_node(self.procs[name].spec)

    def request_stop(self) -> None:
        self._stop_requested.set()

    def wait(self, timeout: float | None = None, poll_s: float = 0.1,
             watch: bool = True) -> str | None:
        """Block until a stop is requested, ``timeout`` passes, or (``watch``) a node exits.

        Returns the name of the node that exited first, or ``None``.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._stop_requested.is_set():
            if self.failure is not None:
                name, reason = self.failure
                self.log(f"{name} did not come up ({reason}); shutting the graph down")
                return name
            if watch:
                for name, p in self.procs.items():
                    code = p.popen.poll()
                    if code is not None:
                        self.log(f"{name} exited with code {code}; shutting the graph down")
                        return name
            if deadline is not None and time.monotonic() >= deadline:
                return None
            self._stop_requested.wait(poll_s)
        return None

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        """Stop every node: SIGINT, then SIGTERM, then SIGKILL; return the exit codes."""
        self._stopping = True
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0),
                            (signal.SIGKILL, 2.0)):
            running = [p for p in self.procs.values() if p.popen.poll() is None]
            if not running:
                break
            for p in running:
                try:
                    p.popen.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            for p in running:
                try:
                    p.popen.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            if sig != signal.SIGINT:
                names = [p.spec.name for p in running]
                self.log(f"sent {signal.Signals(sig).name} to {', '.join(names)}")
        for name, p in self.procs.items():
            if p.reader is not None:
                p.reader.join(timeout=2.0)
            self.exit_codes[name] = p.popen.poll()
        with self._client_lock:
            if self._client is not None:
                self._client.close()
                self._client = None
        return dict(self.exit_codes)

    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run(graph: GraphSpec, env: Mapping[str, str] | None = None,
        duration_s: float | None = None, target: str = "active") -> int:
    """Run a graph in the foreground until Ctrl-C/SIGTERM, ``duration_s``, a node exits or a
    node's configure fails (its reason is logged).

    Exit code 0 when a requested shutdown found every node exiting 0, else 1.
    """
    launcher = Launcher(graph, env=env, target=target)
    previous = {}

    def _handler(signum: int, _frame: object) -> None:
        launcher.log(f"received {signal.Signals(signum).name}; stopping")
        launcher.request_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, _handler)
    try:
        launcher.start()
        died = launcher.wait(timeout=duration_s)
    finally:
        codes = launcher.stop()
        for sig, h in previous.items():
            signal.signal(sig, h)
    summary = ", ".join(f"{n}={c}" for n, c in codes.items())
    launcher.log(f"all nodes stopped (exit codes: {summary})")
    if died is not None:
        return 1
    return 0 if all(c == 0 for c in codes.values()) else 1
