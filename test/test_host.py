"""The one-process layout of ``system`` (``uav_tracking.ros.host``): its nodes file, and a bad
node argument failing the whole process with one line, as a node alone does. That the nodes in one
process fly as ``simulate`` does, and end on every signal, is tested with ``system`` itself
(test_ros_system.py, test_processes.py)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from conftest import CONFIG, ROOT


def run_container(tmp_path, listing):
    path = tmp_path / "nodes.json"
    path.write_text(listing if isinstance(listing, str) else json.dumps(listing))
    return subprocess.run([sys.executable, "-m", "uav_tracking.ros.host", str(path)], capture_output=True,
                          text=True, cwd=ROOT, timeout=60, env=dict(os.environ, ROS_DOMAIN_ID="49"))


@pytest.mark.parametrize("listing, message", [
    ("[{", "nodes.json"),
    ("[]", "expected a non-empty JSON list of nodes"),
    ([{"role": "uav_nodes", "ros_args": []}], "node 0: expected {'role': one of"),
    ([{"role": "uav_node", "ros_args": "-p x:=1"}], "node 0: expected"),
])
def test_a_bad_nodes_file_exits_2_with_one_line(tmp_path, listing, message):
    result = run_container(tmp_path, listing)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("host: error: ") and message in lines[0], lines


def test_one_node_with_a_bad_parameter_fails_the_process_with_one_line(tmp_path):
    params = ["--params-file", str(CONFIG / "paper_2uav.yaml")]
    result = run_container(tmp_path, [{"role": "target_sim", "ros_args": params},
                                      {"role": "uav_node", "ros_args": ["-r", "__ns:=/uav1", *params,
                                                                        "-p", "standoff_radius:=-5.0"]}])
    assert result.returncode == 2, result.stderr
    assert "standoff_radius: must be positive" in result.stderr and "Traceback" not in result.stderr


def test_a_bad_params_file_of_any_node_is_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    time_step: -1.0\n")
    result = run_container(tmp_path, [{"role": "target_sim", "ros_args": ["--params-file", str(CONFIG / "paper_2uav.yaml")]},
                                      {"role": "radar_node", "ros_args": ["--params-file", str(bad)]}])
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "uav_ids: missing" in lines[0], lines
