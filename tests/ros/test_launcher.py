"""The project launcher: graph files, command lines, log forwarding, clean shutdown."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mfdi_ros import launcher
from mfdi_ros.arguments import parse_fault, parse_set

REPO = Path(__file__).resolve().parents[2]


def _graph(tmp_path: Path, nodes: str, params: str = "") -> Path:
    (tmp_path / "p.yaml").write_text(params or "/**:\n  ros__parameters: {}\n")
    path = tmp_path / "g.yaml"
    path.write_text(f"params_file: p.yaml\nnodes:\n{nodes}")
    return path


def test_default_graph_and_params_are_consistent():
    g = launcher.load_graph(REPO / "config" / "graph.yaml")
    assert {n.executable for n in g.nodes} == set(launcher.EXECUTABLES)
    assert g.params_file == (REPO / "config" / "mfdi.yaml").resolve()
    import yaml
    params = yaml.safe_load(g.params_file.read_text())
    assert {n.name for n in g.nodes} <= set(params)


def test_graph_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError):
        launcher.load_graph(tmp_path / "missing.yaml")
    bad = _graph(tmp_path, "  - {name: a, executable: nope}\n")
    with pytest.raises(ValueError, match="unknown executable 'nope'"):
        launcher.load_graph(bad)
    dup = _graph(tmp_path, "  - {name: a, executable: fault_monitor}\n"
                           "  - {name: a, executable: fault_monitor}\n")
    with pytest.raises(ValueError, match="duplicate node names: a"):
        launcher.load_graph(dup)


def test_node_command_line(tmp_path):
    g = launcher.load_graph(_graph(tmp_path, "  - {name: sim, executable: ema_simulator, "
                                             "parameters: {fault: [0.3, 0, 0, 0, 0, 0, 0], "
                                             "fidelity: hf}}\n"))
    cmd = launcher.node_command(g.nodes[0], g, python="py")
    assert cmd[:3] == ["py", "-m", "mfdi_ros.ema_simulator"]
    assert "__node:=sim" in cmd and str(tmp_path / "p.yaml") in cmd
    assert "fault:=[0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]" in cmd and "fidelity:=hf" in cmd
    # the launcher uses a node-specific overrides file (a -p override is only a wildcard)
    f = launcher.write_overrides(g.nodes[0], g, tmp_path)
    cmd = launcher.node_command(g.nodes[0], g, python="py", overrides_file=f)
    assert cmd[-2:] == ["--params-file", str(f)] and "-p" not in cmd
    import yaml
    assert yaml.safe_load(f.read_text()) == {"sim": {"ros__parameters": {
        "fault": [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "fidelity": "hf"}}}


def test_overrides_beat_the_shared_params_file(tmp_path, ros_env):
    """A per-node override wins over the node's entry in the shared file (run a real node)."""
    params = ("mfdi_fault_monitor:\n  ros__parameters: {status_prefix: from_file, "
              "log_file: ''}\n")
    g = launcher.load_graph(_graph(tmp_path, "  - {name: mfdi_fault_monitor, executable: "
                                             "fault_monitor, parameters: {log_file: "
                                             f"'{tmp_path / 'est.jsonl'}'}}}}\n", params))
    lines: list[str] = []
    la = launcher.Launcher(g, env=ros_env, output=None)
    la.on_line.append(lambda n, s: lines.append(s))
    la.start()
    try:
        assert la.wait_up(180), la.failure
    finally:
        la.stop()
    assert any(f"log_file={tmp_path / 'est.jsonl'}" in s and "status_prefix=from_file" in s
               for s in lines), lines


def test_cli_parsers():
    assert parse_set(["a.b=1", "n.fault=[0.1, 0.2]"]) == [("a", "b", 1), ("n", "fault",
                                                                          [0.1, 0.2])]
    with pytest.raises(ValueError, match="NODE.PARAM=VALUE"):
        parse_set(["nodot=1"])
    assert parse_fault("0.3,0,0,0,0,0,0") == [0.3] + [0.0] * 6
    with pytest.raises(ValueError, match="7 values"):
        parse_fault("0.3,0")
    with pytest.raises(ValueError, match="7 values"):
        parse_fault("2,0,0,0,0,0,0")


def test_launcher_forwards_output_and_stops_all_when_one_dies(tmp_path, ros_env):
    g = launcher.load_graph(_graph(tmp_path, "  - {name: mon_a, executable: fault_monitor}\n"
                                             "  - {name: mon_b, executable: fault_monitor}\n"))
    lines: list[tuple[str, str]] = []
    la = launcher.Launcher(g, env=ros_env, output=None)
    la.on_line.append(lambda n, s: lines.append((n, s)))
    la.start()
    try:
        assert len(la.alive()) == 2
        assert la.wait_up(180), la.failure  # both active (started, configured, activated)
        assert la.states == {"mon_a": "active", "mon_b": "active"}
        assert any(n == "launch" and s == "mon_b: active" for n, s in lines)
        la.kill_node("mon_a", signal.SIGKILL)
        assert la.wait(timeout=10) == "mon_a"
    finally:
        codes = la.stop(timeout_s=10)
    assert codes["mon_a"] == -signal.SIGKILL
    assert codes["mon_b"] == 0  # stopped cleanly with SIGINT
    assert any(n == "launch" and "mon_a exited" in s for n, s in lines)


def test_mfdi_launch_ctrl_c_exits_zero(tmp_path, ros_env):
    graph = _graph(tmp_path, "  - {name: mon_a, executable: fault_monitor}\n"
                             "  - {name: mon_b, executable: fault_monitor, "
                             "parameters: {status_prefix: x}}\n")
    proc = subprocess.Popen([sys.executable, "-m", "mfdi_core.cli", "launch", str(graph)],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        out = []
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and sum(
                f"[launch] {n}: active" in s for s in out for n in ("mon_a", "mon_b")) < 2:
            out.append(proc.stdout.readline())
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(out) + rest
    assert proc.returncode == 0, text
    assert "[launch] received SIGINT; stopping" in text
    assert "exit codes: mon_a=0, mon_b=0" in text


def test_mfdi_launch_stops_with_the_reason_of_a_failed_configure(tmp_path, ros_env):
    bad = tmp_path / "no_such_dir" / "est.jsonl"
    graph = _graph(tmp_path, "  - {name: mon_a, executable: fault_monitor}\n"
                             "  - {name: mon_b, executable: fault_monitor, "
                             f"parameters: {{log_file: '{bad}'}}}}\n")
    proc = subprocess.run([sys.executable, "-m", "mfdi_core.cli", "launch", str(graph)],
                          env=ros_env, capture_output=True, text=True, timeout=300)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text
    assert f"[launch] mon_b: configure failed: FileNotFoundError: [Errno 2] No such file or " \
           f"directory: '{bad}'" in text, text
    assert "mon_b did not come up" in text and "mon_a: active" not in text, text


def test_target_state_inactive_then_mfdi_lifecycle_activates(tmp_path, ros_env):
    g = launcher.load_graph(_graph(tmp_path, "  - {name: mon_c, executable: fault_monitor}\n"))
    la = launcher.Launcher(g, env=ros_env, output=None, target="inactive")
    la.start()
    try:
        assert la.wait_up(180), la.failure
        assert la.states == {"mon_c": "inactive"}
        cli = [sys.executable, "-m", "mfdi_core.cli", "lifecycle"]
        out = subprocess.run([*cli, "set", "mon_c", "activate", "--timeout", "120"],
                             env=ros_env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0 and "/mon_c: activate -> active" in out.stdout, out
        out = subprocess.run([*cli, "set", "mon_c", "configure", "--timeout", "120"],
                             env=ros_env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 1 and "configure failed (the node is active" in out.stdout, \
            out
        out = subprocess.run([*cli, "list"], env=ros_env, capture_output=True, text=True,
                             timeout=300)
        assert out.returncode == 0 and "/mon_c: active" in out.stdout, out
    finally:
        codes = la.stop()
    assert codes == {"mon_c": 0}


def _recording_launch_modules(share: Path):
    """Stand-ins for ``launch``/``launch_ros`` (not on PyPI, so the real ones cannot run here):
    they record the actions the launch file builds, so its logic can be checked."""
    import types

    class Action:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    class LaunchConfiguration:
        values: dict = {}

        def __init__(self, name):
            self.name = name

        def perform(self, _context):
            return self.values.get(self.name, "")

    mods = {name: types.ModuleType(name) for name in (
        "launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions",
        "ament_index_python", "ament_index_python.packages")}
    mods["launch"].LaunchDescription = lambda actions: list(actions)
    mods["launch.actions"].DeclareLaunchArgument = Action
    mods["launch.actions"].OpaqueFunction = Action
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = Action
    mods["ament_index_python.packages"].get_package_share_directory = lambda _pkg: str(share)
    return mods, LaunchConfiguration


def test_launch_file_starts_the_graph_of_graph_yaml(tmp_path, monkeypatch):
    import runpy

    import yaml

    share = tmp_path / "share"
    (share / "config").mkdir(parents=True)
    for f in ("graph.yaml", "mfdi.yaml"):
        (share / "config" / f).write_text((REPO / "config" / f).read_text())
    mods, config = _recording_launch_modules(share)
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    config.values = {"fault": "0.3,0,0,0,0,0,0"}
    ld = runpy.run_path(str(REPO / "launch" / "mfdi.launch.py"))["generate_launch_description"]()
    opaque = [a for a in ld if "function" in a.kwargs][0]
    nodes = opaque.kwargs["function"](None)
    graph = yaml.safe_load((REPO / "config" / "graph.yaml").read_text())
    assert [(n.kwargs["name"], n.kwargs["executable"]) for n in nodes] == \
        [(s["name"], s["executable"]) for s in graph["nodes"]]
    scripts = (REPO / "setup.py").read_text()
    for n in nodes:
        assert n.kwargs["package"] == "mfdi"
        assert f'"{n.kwargs["executable"]} = mfdi_ros.' in scripts, n.kwargs["executable"]
        assert n.kwargs["parameters"][0] == str(share / "config" / "mfdi.yaml")
    sim = [n for n in nodes if n.kwargs["executable"] == "ema_simulator"][0]
    assert sim.kwargs["parameters"][-1]["fault"] == [0.3, 0, 0, 0, 0, 0, 0]


def test_launch_commands_do_not_import_rclpy():
    code = ("import sys, mfdi_core.cli as c; c.build_parser(); "
            "print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ), check=True)
    assert out.stdout.strip() == "False"


def test_demo_module_and_mfdi_demo_take_the_same_arguments():
    """``python -m mfdi_ros.demo`` and ``mfdi demo`` share one argument definition."""
    def options(argv: list[str]) -> set[str]:
        out = subprocess.run([sys.executable, *argv, "--help"], capture_output=True, text=True,
                             env=dict(os.environ), check=True).stdout
        return {w.strip("[],") for w in out.split() if w.startswith(("--", "[--"))}

    direct = options(["-m", "mfdi_ros.demo"])
    via_cli = options(["-m", "mfdi_core.cli", "demo"])
    assert {"--fault", "--method", "--budget", "--timeout", "--png", "--json"} <= direct
    assert direct == via_cli
