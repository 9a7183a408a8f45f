"""The node executables run by hand, as a hostile user would: bad params files, a misspelt key,
signals, a lockstep mission that ends; and the barrier's bookkeeping when a UAV falls silent.

Each bad input: exit status 2, exactly one line on stderr naming the file (and the key), no
traceback, within 30 s. A lockstep mission run by hand ends every node with status 0.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from uav_tracking.ros.system import Graph, mission_nodes, ros_environment

from conftest import CONFIG, ROOT, signals_as_default
from ros_helpers import short_scenario

NODES = ["uav_node", "radar_node", "target_sim", "orchestrator"]
DOMAIN = 56


def node_command(node, *ros_args, bag=None):
    extra = {"uav_node": ["-r", "__ns:=/uav1"], "orchestrator": ["-p", f"bag_path:={bag}"]}.get(node, [])
    return [sys.executable, "-m", f"uav_tracking.ros.{node}", "--ros-args", *extra, *ros_args]


def run_node(node, *ros_args, bag=None):
    return subprocess.run(node_command(node, *ros_args, bag=bag), capture_output=True, text=True, cwd=ROOT,
                          timeout=30, env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN)))


def scenario_with(tmp_path, name, change):
    """A copy of the paper scenario, changed by ``change(document)``."""
    document = yaml.safe_load((CONFIG / "paper_2uav.yaml").read_text())
    change(document)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def bad_files(tmp_path):
    """name -> (params file, what the one line must also name)."""
    malformed = tmp_path / "malformed.yaml"
    malformed.write_text("/**:\n  ros__parameters: [1, 2\n")
    not_params = tmp_path / "list.yaml"
    not_params.write_text("- 1\n- 2\n")
    mixed = tmp_path / "mixed.yaml"            # YAML, but not for rcl (a node's own file: no '/**')
    mixed.write_text(yaml.safe_dump({"/other_node": {"ros__parameters": {"values": [1, "a"]}}}))
    unknown = scenario_with(tmp_path, "unknown.yaml", lambda d: d["/**"]["ros__parameters"]["planner"].update(horizn=5))
    return {"missing": (tmp_path / "missing.yaml", "cannot read"),
            "malformed": (malformed, "not valid YAML"),
            "not parameters": (not_params, "not a ROS 2 parameters file"),
            "rcl rejects": (mixed, "not a valid ROS 2 parameters file"),
            "unknown key": (unknown, "horizn")}


def assert_one_line_error(result, *names):
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr and "error:" in lines[0]
    for name in names:
        assert str(name) in lines[0], lines[0]


@pytest.mark.parametrize("node", NODES)
def test_a_bad_params_file_exits_2_with_one_line_naming_it(tmp_path, node):
    bag = tmp_path / "bag"
    for case, (path, detail) in bad_files(tmp_path).items():
        started = time.monotonic()
        result = run_node(node, "--params-file", str(path), bag=bag)
        assert_one_line_error(result, path, detail)
        assert time.monotonic() - started < 30, case
    assert not bag.exists()                      # refused before anything was recorded


def test_the_nodes_accept_what_simulate_accepts_and_reject_what_it_rejects(tmp_path):
    unknown = bad_files(tmp_path)["unknown key"][0]
    simulate = subprocess.run([sys.executable, "-m", "uav_tracking.cli", "simulate", "--config", str(unknown)],
                              capture_output=True, text=True, cwd=ROOT, timeout=60)
    node = run_node("radar_node", "--params-file", str(unknown))
    assert simulate.returncode == node.returncode == 2
    # The same message, after the program's name.
    assert simulate.stderr.strip().split("error: ", 1)[1] == node.stderr.strip().split("error: ", 1)[1]


def test_unknown_keys_in_a_node_section_or_on_the_command_line_are_refused(tmp_path):
    own_section = scenario_with(tmp_path, "own.yaml", lambda d: d.update(
        {"/uav1/uav_node": {"ros__parameters": {"barrier_timeot": 1.0}}}))
    assert_one_line_error(run_node("uav_node", "--params-file", str(own_section)), own_section, "barrier_timeot")
    command_line = run_node("uav_node", "--params-file", str(CONFIG / "paper_2uav.yaml"), "-p", "planner.horizn:=5")
    assert_one_line_error(command_line, "planner.horizn")
    # The node's own parameters, in its own section or with -p, are legitimate overrides; another
    # node's section does not concern it.
    fine = scenario_with(tmp_path, "fine.yaml", lambda d: d.update(
        {"/uav1/uav_node": {"ros__parameters": {"barrier_timeout": 1.0}},
         "/orchestrator": {"ros__parameters": {"no_such_thing": 1.0}}}))
    process = subprocess.Popen(node_command("uav_node", "--params-file", str(fine), "-p", "mode:=lockstep",
                                            "-p", "use_sim_time:=true"),
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN)), preexec_fn=signals_as_default)
    try:
        time.sleep(4.0)
        assert process.poll() is None, process.communicate()[0]
    finally:
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=20)
    assert process.returncode == 0 and "ready" in output, output


@pytest.mark.parametrize("override, names", [
    # rcl drops a -p of another type than the params file's (rclpy reads the file's): the node
    # ran with the file's seed, horizon or duration without a word
    ("seed:=1.5", ["-p seed:=1.5", "expected an integer", "the node holds 1"]),
    ("planner.horizon:=10.0", ["-p planner.horizon:=10.0", "expected an integer", "the node holds 9"]),
    ("duration:=20s", ["-p duration:=20s", "expected a number", "the node holds 1000.0"]),
    # ... or takes it and rclpy refuses the type: the schema's reason, as simulate gives it
    ("duration:=20", ["duration", "write 20.0, not 20"]),
])
def test_a_command_line_value_of_the_wrong_type_is_refused_not_dropped(override, names):
    result = run_node("radar_node", "--params-file", str(CONFIG / "paper_2uav.yaml"), "-p", override)
    assert_one_line_error(result, *names)


def test_command_line_values_that_rcl_applies_pass_the_dropped_override_check(tmp_path):
    """Spellings rcl reads as the file's type are applied (its boolean words y and n, octal and
    hexadecimal integers, hexadecimal floats), and a later params file or a node's own section
    overrides a -p legitimately: none is refused (review found the first check refusing several).
    And the check catches what rcl silently dropped, naming what the node holds."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from uav_tracking.ros.params import reject_dropped_overrides
    from uav_tracking.sim.scenario import ConfigError

    paper = str(CONFIG / "paper_2uav.yaml")
    own_section = tmp_path / "own.yaml"
    own_section.write_text("probe:\n  ros__parameters:\n    seed: 4\n")
    cases = [(["-p", "duration:=1e3"], None), (["-p", "seed:=0x2"], None), (["-p", "safety.enabled:=off"], None),
             (["-p", "safety.enabled:=Y"], None), (["-p", "use_sim_time:=n"], None), (["-p", "seed:=010"], None),
             (["-p", "duration:=0x1p9"], None), (["-p", "duration:=-.inf"], None),
             (["-p", "name:=other"], None), (["-p", "name:='it''s'"], None), (["-p", "x:seed:=2.5"], None),
             (["-p", "seed:=2.5", "--params-file", paper], None),              # the file has the last word
             (["--params-file", str(own_section), "-p", "seed:=2.5"], None),   # the node's section rules
             (["-p", "probe:planner.horizon:=x"], None),                       # applied: declare refuses it
             (["-p", "uav_ids:=[1.0,2.0]"], None),                             # arrays are not judged
             (["-p", "duration:=abc"], "-p duration:=abc"),
             (["-p", "planner.horizon:=7.5"], "-p planner.horizon:=7.5"),
             (["-p", "seed:=5", "-p", "seed:=1.5"], "the node holds 5")]
    for extra, refused in cases:
        argv = ["probe", "--ros-args", "--params-file", paper, *extra]
        context = Context()
        rclpy.init(args=argv, context=context)
        try:
            node = Node("probe", context=context)
            try:
                if refused is None:
                    reject_dropped_overrides(node, argv)
                else:
                    with pytest.raises(ConfigError, match=refused):
                        reject_dropped_overrides(node, argv)
            finally:
                node.destroy_node()
        finally:
            rclpy.shutdown(context=context)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_node_in_order_without_rosout_errors(tmp_path, signum):
    bag = tmp_path / "bag"
    process = subprocess.Popen(node_command("orchestrator", "--params-file", str(CONFIG / "paper_2uav.yaml"),
                                            "-p", "progress:=false", bag=bag),
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN + 1)), preexec_fn=signals_as_default)
    deadline = time.monotonic() + 30
    while not bag.exists():
        assert time.monotonic() < deadline and process.poll() is None, "the orchestrator did not start"
        time.sleep(0.1)
    time.sleep(1.0)
    process.send_signal(signum)
    output, _ = process.communicate(timeout=10)
    assert process.returncode == 0, output
    assert "Failed to publish log message to rosout" not in output, output
    assert "bag closed" in output                      # its close ran, and logged
    assert (bag / "metadata.yaml").exists()


@pytest.mark.parametrize("sim_time", [True, False])
def test_nodes_run_by_hand_in_lockstep_exit_0_when_the_mission_ends(tmp_path, sim_time):
    """With or without use_sim_time (the README's by-hand run has it; lockstep's stamps are /clock's
    either way)."""
    from uav_tracking.ros.system import claim_domain

    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=10.0)
    claim = claim_domain()
    graph = Graph(tmp_path / "logs", ros_environment(claim.domain_id))
    try:
        graph.start(mission_nodes(scenario_file, [1, 2], tmp_path / "bag", progress=False, use_sim_time=sim_time))
        deadline = time.monotonic() + 120
        while any(process.poll() is None for process in graph.processes.values()):
            assert time.monotonic() < deadline, {n: p.poll() for n, p in graph.processes.items()}
            time.sleep(0.1)
    finally:
        graph.stop(timeout=5)
        claim.release()
    codes = {name: process.returncode for name, process in graph.processes.items()}
    failed = {name: (tmp_path / "logs" / f"{name}.log").read_text()[-3000:] for name, code in codes.items() if code}
    assert codes == {name: 0 for name in ("target_sim", "radar_node", "vehicle1", "vehicle2", "uav1", "uav2",
                                          "orchestrator")}, failed        # a stuck node's log: where it hung
    for name in ("target_sim", "radar_node", "uav1", "uav2"):
        log = (tmp_path / "logs" / f"{name}.log").read_text()
        assert "the orchestrator ended the mission (mission paper_2uav complete: 20 steps)" in log, log
        assert "Failed to publish log message to rosout" not in log, log
    assert (tmp_path / "bag" / "metadata.yaml").exists()


def test_a_lost_uav_run_by_hand_in_lockstep_without_sim_time_dies_at_its_loss_time(tmp_path):
    """Its vehicle stops at the loss; the uav_node dies on /clock. It used to die on its node clock,
    which without use_sim_time is the epoch: at once, long before its loss time."""
    from uav_tracking.ros.system import claim_domain

    scenario_file = short_scenario(CONFIG / "paper_2uav.yaml", tmp_path / "s.yaml", duration=8.0,
                                   faults={"lost_uavs": [2], "loss_times": [4.0]})
    claim = claim_domain()
    graph = Graph(tmp_path / "logs", ros_environment(claim.domain_id))
    try:
        graph.start(mission_nodes(scenario_file, [1, 2], tmp_path / "bag", progress=False, use_sim_time=False))
        assert graph.wait_for_exit(120), {n: p.poll() for n, p in graph.processes.items()}
    finally:
        graph.stop(timeout=5)
        claim.release()
    codes = {name: process.returncode for name, process in graph.processes.items()}
    assert codes.pop("uav2") == -signal.SIGKILL and set(codes.values()) == {0}, codes
    assert "UAV 2 is lost at 4.0 s" in (tmp_path / "logs" / "uav2.log").read_text()


@pytest.mark.parametrize("node", [*NODES, "vehicle_sim"])
def test_a_node_command_line_that_is_not_one_says_so_and_help_prints_the_usage(node):
    """Every node said "parameters of /uav_node: uav_ids: missing" to --help, to no arguments, to a
    stray word and to a --params-file without --ros-args (newcomer's try)."""
    def node_run(*argv):
        return subprocess.run([sys.executable, "-m", f"uav_tracking.ros.{node}", *argv], capture_output=True,
                              text=True, cwd=ROOT, timeout=30, env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN)))

    for help_flag in ("--help", "-h"):
        shown = node_run(help_flag)
        assert shown.returncode == 0 and shown.stdout.startswith(f"usage: {node} --ros-args --params-file"), shown
        assert f"{node}: " in shown.stdout and "docs/ros-interface.md" in shown.stdout and ":class:" not in shown.stdout
    paper = str(CONFIG / "paper_2uav.yaml")
    for argv, needle in ((), "no --params-file"), (("--ros-args",), "no --params-file"), \
            (("foo",), "unrecognized arguments: foo"), (("--params-file", paper), f"unrecognized arguments: "
                                                                                 f"--params-file {paper}"), \
            (("--ros-args", "--params-file", paper, "--", "extra"), "unrecognized arguments: extra"):
        result = node_run(*argv)
        assert_one_line_error(result, f"{node}: error: {needle}", f"{node} --help")
    # The mission as -p values alone is a command line too (review): the parameters are judged.
    assert_one_line_error(node_run("--ros-args", "-p", "uav_ids:=[1, 2]"), f"{node}: error: parameters of ",
                          "name: missing")
