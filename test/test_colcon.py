"""`colcon build` installs the node executables where `ros2 run` looks, and they start."""
from __future__ import annotations

import ast
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT, signals_as_default

PACKAGE = "uav_tracking"
EXECUTABLES = ("uav_node", "target_sim", "radar_node", "orchestrator")
IGNORED = shutil.ignore_patterns(".git", ".venv", "build", "install", "log", "bags", "__pycache__",
                                 "*.egg-info", ".pytest_cache", ".hypothesis", "out",
                                 "*.so", "_kernel.c", "_estimation.c")     # the extensions: colcon builds them afresh


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A colcon workspace with this package built and installed (once for the module)."""
    workspace = tmp_path_factory.mktemp("colcon") / "ws"
    source = workspace / "src" / PACKAGE
    shutil.copytree(ROOT, source, ignore=IGNORED)
    colcon = Path(sys.executable).parent / "colcon"
    build = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=workspace,
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return workspace


def console_scripts() -> list[str]:
    """The names of setup.py's console_scripts entry points."""
    for node in ast.walk(ast.parse((ROOT / "setup.py").read_text())):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    return [ast.literal_eval(item).split("=")[0].strip() for item in value.elts]
    raise AssertionError("setup.py has no console_scripts")


def ros2run_executable_path(package_name: str, executable_name: str):
    """ros2run's lookup (ros2cli jazzy: ros2run.api.get_executable_path over
    ros2pkg.api.get_executable_paths), on POSIX: every executable file under
    get_package_prefix(package)/lib/<package> (folders starting with "." skipped), then the one
    whose basename is the executable's name; None if none, an error if several."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix_path = get_package_prefix(package_name)
    except (PackageNotFoundError, ValueError):
        raise AssertionError(f"ros2 run: package {package_name!r} not found") from None
    base_path = os.path.join(prefix_path, "lib", package_name)
    paths = []
    for dirpath, dirnames, filenames in os.walk(base_path):
        dirnames[:] = sorted(d for d in dirnames if d[0] not in ["."])
        for filename in sorted(filenames):
            path = os.path.join(dirpath, filename)
            if os.access(path, os.X_OK):
                paths.append(path)
    matches = [p for p in paths if os.path.basename(p) == executable_name]
    assert len(matches) <= 1, f"ros2 run: several executables named {executable_name}: {matches}"
    return matches[0] if matches else None


def test_every_console_script_resolves_as_ros2_run_does_and_runs(workspace, tmp_path, monkeypatch):
    prefix = workspace / "install" / PACKAGE
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    from ament_index_python.packages import get_package_prefix

    assert Path(get_package_prefix(PACKAGE)) == prefix
    scripts = console_scripts()
    assert set(EXECUTABLES) | {"uav-tracking"} <= set(scripts)
    missing = tmp_path / "missing.yaml"
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix), ROS_DOMAIN_ID="45",
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    for name in scripts:
        path = ros2run_executable_path(PACKAGE, name)
        assert path is not None, f"ros2 run {PACKAGE} {name}: no executable found"
        assert Path(path) == prefix / "lib" / PACKAGE / name
        assert Path(path).is_file() and os.access(path, os.X_OK), path
        # As `ros2 run` runs it: the path itself, in the workspace's environment.
        arguments = ["--help"] if name == "uav-tracking" else ["--ros-args", "--params-file", str(missing)]
        started = time.monotonic()
        done = subprocess.run(["bash", "-c", f'source {workspace}/install/setup.bash && exec "$0" "$@"', path,
                               *arguments], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
        elapsed = time.monotonic() - started
        if name == "uav-tracking":
            assert done.returncode == 0, done.stderr
            assert done.stdout.startswith("usage: uav-tracking") and "replay" in done.stdout
        else:
            assert done.returncode == 2, (name, done.returncode, done.stdout, done.stderr)
            assert done.stderr.strip() == f"{name}: error: {missing}: cannot read: No such file or directory", name
        assert elapsed < 30, (name, elapsed)
    assert ros2run_executable_path(PACKAGE, "no_such_node") is None


def test_colcon_build_installs_and_an_installed_executable_starts(workspace, tmp_path):
    lib = workspace / "install" / PACKAGE / "lib" / PACKAGE
    for name in EXECUTABLES:
        assert (lib / name).is_file() and os.access(lib / name, os.X_OK), name
    config = workspace / "install" / PACKAGE / "share" / PACKAGE / "config" / "paper_2uav.yaml"
    assert config.is_file()
    command = (f"source {workspace}/install/setup.bash && exec {lib}/uav_node --ros-args -r __ns:=/uav1 "
               f"--params-file {config} -p mode:=realtime")
    env = dict(os.environ, ROS_DOMAIN_ID="44", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    log = tmp_path / "uav_node.log"
    with open(log, "w") as handle:
        process = subprocess.Popen(["bash", "-c", command], cwd=tmp_path, env=env, stdout=handle,
                                   stderr=subprocess.STDOUT, preexec_fn=signals_as_default)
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
    # The installed copy ran, not the source tree, with the planner kernel built into it.
    where = subprocess.run(
        ["bash", "-c", f"source {workspace}/install/setup.bash && cd / && {sys.executable} -c "
                       "'import uav_tracking; from uav_tracking.core import _kernel; "
                       "print(uav_tracking.__file__); print(_kernel.__file__)'"],
        capture_output=True, text=True, env=env)
    package_file, kernel_file = where.stdout.split()
    assert "lib/python" in package_file, where
    assert Path(kernel_file).parent == Path(package_file).parent / "core", where
    assert kernel_file.endswith(".so") and Path(kernel_file).is_relative_to(workspace / "install"), where


def test_pip_builds_the_package_in_isolation_with_its_kernel(tmp_path):
    """`pip install .` builds in an isolated environment: pyproject.toml's [build-system] names
    Cython (it failed without: setup.py imports it). The wheel holds the compiled kernel."""
    import tomllib

    requirements = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    fetched = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", "-d", str(tmp_path / "req"),
                              *requirements], capture_output=True, text=True, timeout=300)
    if fetched.returncode != 0:
        pytest.skip(f"no package index offers the build requirements {requirements}: {fetched.stderr[-300:]}")
    source = tmp_path / PACKAGE
    shutil.copytree(ROOT, source, ignore=IGNORED)
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path / "dist"),
                            str(source)], capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    import zipfile

    (wheel,) = (tmp_path / "dist").glob("uav_tracking-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert any(name.startswith("uav_tracking/core/_kernel.") and name.endswith(".so") for name in names), names
