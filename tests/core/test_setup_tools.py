"""`make setup` stops first, naming the missing build tool and its Debian package."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _path_with(tmp_path: Path, tools: list[str]) -> str:
    bindir = tmp_path / "bin"
    bindir.mkdir()
    for tool in tools:
        found = shutil.which(tool)
        assert found, tool
        os.symlink(found, bindir / tool)
    return str(bindir)


@pytest.mark.parametrize("missing, package", [("cmake", "cmake"), ("cc", "gcc")])
def test_setup_names_missing_tool_before_doing_anything(tmp_path, missing, package):
    tools = ["make", "sh", "bash", "python3", "cmake", "cc", "gcc", "c++", "g++"]
    tools = [t for t in tools if not (t == missing or (missing == "cc" and t in ("gcc",)))]
    work = tmp_path / "repo"
    work.mkdir()
    shutil.copy(REPO / "Makefile", work / "Makefile")
    shutil.copy(REPO / "requirements.txt", work / "requirements.txt")
    env = dict(os.environ, PATH=_path_with(tmp_path, tools))
    out = subprocess.run(["make", "setup"], cwd=work, env=env, capture_output=True, text=True)
    assert out.returncode != 0
    assert missing in out.stderr and f"apt-get install {package}" in out.stderr
    assert not (work / ".venv").exists()  # nothing was done
