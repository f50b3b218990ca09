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
from mfdi_ros.launch_commands import parse_fault, parse_set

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
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not any("ready" in s for s in lines):
            time.sleep(0.05)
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
        time.sleep(1.5)  # let both finish start-up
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
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            out.append(line)
            if "started mon_b" in line:
                break
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(out) + rest
    assert proc.returncode == 0, text
    assert "[launch] received SIGINT; stopping" in text
    assert "exit codes: mon_a=0, mon_b=0" in text


def test_launch_file_is_importable_where_launch_exists():
    pytest.importorskip("launch")
    pytest.importorskip("launch_ros")
    import runpy
    mod = runpy.run_path(str(REPO / "launch" / "mfdi.launch.py"))
    assert mod["generate_launch_description"]() is not None


def test_launch_commands_do_not_import_rclpy():
    code = ("import sys, mfdi_core.cli as c; c.build_parser(); "
            "print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ), check=True)
    assert out.stdout.strip() == "False"
