"""The ROS-native route: a plain ``colcon build`` at the repository root builds both packages."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
IGNORE = shutil.ignore_patterns(".venv", "build", "install", "log", ".git", "__pycache__",
                                "*.egg-info", ".pytest_cache", ".ruff_cache", "runs", "results")


def test_colcon_build_of_a_copy_yields_importable_mfdi_msgs(tmp_path):
    work = tmp_path / "ws"
    shutil.copytree(REPO, work, ignore=IGNORE)
    venv = Path(sys.prefix)
    env = dict(os.environ, AMENT_PREFIX_PATH=str(venv))
    colcon = venv / "bin" / "colcon"
    listed = subprocess.run([str(colcon), "list", "--names-only"], cwd=work, env=env,
                            capture_output=True, text=True, check=True).stdout.split()
    assert sorted(listed) == ["mfdi", "mfdi_msgs"]
    build = subprocess.run([str(colcon), "build", "--event-handlers", "console_cohesion+"],
                           cwd=work, env=env, capture_output=True, text=True, timeout=900)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    assert "2 packages finished" in build.stdout + build.stderr

    # Use the result the way `source install/setup.bash` would, in a fresh interpreter.
    install = work / "install"
    pyver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    run_env = dict(env)
    run_env["PYTHONPATH"] = os.pathsep.join(
        str(install / pkg / "lib" / pyver / "site-packages") for pkg in ("mfdi_msgs", "mfdi"))
    run_env["LD_LIBRARY_PATH"] = os.pathsep.join(
        [str(install / "mfdi_msgs" / "lib"), os.environ.get("LD_LIBRARY_PATH", "")])
    run_env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [str(install / "mfdi_msgs"), str(install / "mfdi"), str(venv)])
    run_env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    code = ("import mfdi_msgs, mfdi_msgs.msg as m, mfdi_msgs.srv as s;"
            "from rclpy.serialization import serialize_message, deserialize_message;"
            "msg = m.FaultEstimate(names=['friction'], k=[0.25]);"
            "back = deserialize_message(serialize_message(msg), m.FaultEstimate);"
            "assert list(back.k) == [0.25];"
            "s.EvaluateModel.Request(k=[0.0]*7);"
            "print(mfdi_msgs.__file__)")
    out = subprocess.run([sys.executable, "-c", code], env=run_env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert str(install / "mfdi_msgs") in out.stdout
    assert (install / "mfdi" / "lib" / "mfdi" / "mfdi").exists()  # where `ros2 run` looks
