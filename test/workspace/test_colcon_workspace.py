"""The documented ROS 2 workspace route works: `colcon build --paths . msg_defs`.

Builds both packages from this checkout into a fresh workspace (its own build and install
folders, nothing written into the source tree or the venv), sources the generated
`install/setup.bash` and imports the interfaces and the Python packages from there.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


def test_colcon_builds_both_packages(tmp_path: Path) -> None:
    venv = Path(sys.prefix)
    colcon = venv / "bin" / "colcon"
    assert colcon.exists(), "colcon is installed by make setup"
    env = dict(os.environ, VIRTUAL_ENV=str(venv), AMENT_PREFIX_PATH=str(venv),
               CMAKE_PREFIX_PATH=str(venv), PATH=f"{venv / 'bin'}:{os.environ['PATH']}")
    before = sorted(p.name for p in REPO.iterdir())
    build = subprocess.run(
        [str(colcon), "--log-base", str(tmp_path / "log"), "build",
         "--paths", str(REPO), str(REPO / "msg_defs"),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
         "--event-handlers", "console_direct-",
         "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    assert "2 packages finished" in build.stdout

    install = tmp_path / "install"
    index = install / "attitude_stack/share/ament_index/resource_index/packages"
    assert (index / "attitude_stack").exists()
    assert (install / "msg_defs/share/msg_defs/msg/AttitudeMRP.msg").exists()
    packages = ("attitude_common", "attitude_ctrl", "sim_plant", "attitude_hil", "attitude_log",
                "launch_scripts")
    names = " ".join(packages)  # the probe has no single quote: it runs as bash -c '...'
    probe = ("import importlib, msg_defs.msg as m; print(m.__file__); "
             f"[print(importlib.import_module(p).__file__) for p in \"{names}\".split()]")
    # A clean environment, as a user's shell would have before sourcing the workspace.
    clean_env = {"PATH": env["PATH"], "HOME": os.environ.get("HOME", "/root")}
    run = subprocess.run(
        ["bash", "-c", f"source {install}/setup.bash && cd / && {sys.executable} -c '{probe}'"],
        env=clean_env, capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 0, run.stderr
    paths = run.stdout.split()
    assert len(paths) == 1 + len(packages), paths
    assert all(p.startswith(str(install)) for p in paths), paths
    scripts = install / "attitude_stack/lib/attitude_stack"
    names = re.findall(r'^    "([\w-]+) = [\w.]+:\w+",$', (REPO / "setup.py").read_text(),
                       flags=re.MULTILINE)
    assert len(names) >= 9, names  # the nodes, the launcher and the tools
    for name in names:
        assert (scripts / name).is_file(), f"console script {name} not installed in {scripts}"
    assert sorted(p.name for p in REPO.iterdir()) == before, "colcon wrote into the source tree"
    shutil.rmtree(tmp_path / "build", ignore_errors=True)
