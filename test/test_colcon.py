"""`colcon build` installs the node executables where `ros2 run` looks, and they start."""
from __future__ import annotations

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

from conftest import ROOT

EXECUTABLES = ("uav_node", "target_sim", "radar_node", "orchestrator")
IGNORED = shutil.ignore_patterns(".git", ".venv", "build", "install", "log", "bags", "__pycache__",
                                 "*.egg-info", ".pytest_cache", ".hypothesis", "out")


def test_colcon_build_installs_and_an_installed_executable_starts(tmp_path):
    source = tmp_path / "ws" / "src" / "uav_tracking"
    shutil.copytree(ROOT, source, ignore=IGNORED)
    workspace = tmp_path / "ws"
    colcon = Path(sys.executable).parent / "colcon"
    build = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=workspace,
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    lib = workspace / "install" / "uav_tracking" / "lib" / "uav_tracking"
    for name in EXECUTABLES:
        assert (lib / name).is_file() and os.access(lib / name, os.X_OK), name
    config = workspace / "install" / "uav_tracking" / "share" / "uav_tracking" / "config" / "paper_2uav.yaml"
    assert config.is_file()
    command = (f"source {workspace}/install/setup.bash && exec {lib}/uav_node --ros-args -r __ns:=/uav1 "
               f"--params-file {config} -p mode:=realtime")
    env = dict(os.environ, ROS_DOMAIN_ID="44", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    log = tmp_path / "uav_node.log"
    with open(log, "w") as handle:
        process = subprocess.Popen(["bash", "-c", command], cwd=tmp_path, env=env, stdout=handle,
                                   stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while "UAV 1 ready" not in log.read_text():
            assert process.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.2)
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
    assert process.returncode == 0, log.read_text()
    # The installed copy ran, not the source tree.
    assert "lib/python" in subprocess.run(
        ["bash", "-c", f"source {workspace}/install/setup.bash && cd / && {sys.executable} -c "
                       "'import uav_tracking; print(uav_tracking.__file__)'"],
        capture_output=True, text=True, env=env).stdout
