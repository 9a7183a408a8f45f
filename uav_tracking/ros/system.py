"""``uav-tracking system``: the whole graph as separate OS processes on a private ROS domain.

One process per node (target_sim, radar_node, orchestrator, one uav_node per UAV), each in its
own session so that a Ctrl-C reaches each exactly once, through this launcher. The orchestrator
waits for discovery, runs the mission in lockstep and closes the bag; the launcher then stops
the other nodes and returns the bag's path.
"""
from __future__ import annotations

import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import time

import yaml

NODE_MODULES = {
    "target_sim": "uav_tracking.ros.target_sim",
    "radar_node": "uav_tracking.ros.radar_node",
    "orchestrator": "uav_tracking.ros.orchestrator",
    "uav_node": "uav_tracking.ros.uav_node",
}


def resolved_scenario_file(config, out_path, method=None, seed=None, duration=None, faults=None) -> Path:
    """Write the scenario with the command line's overrides applied, as a parameters file."""
    from ..sim.scenario import merge_faults

    document = yaml.safe_load(Path(config).read_text())
    parameters = document["/**"]["ros__parameters"]
    if faults is not None:
        parameters = merge_faults(parameters, faults)
    if method is not None:
        parameters["method"] = method
    if seed is not None:
        parameters["seed"] = int(seed)
    if duration is not None:
        parameters["duration"] = float(duration)
    out_path = Path(out_path)
    out_path.write_text(yaml.safe_dump({"/**": {"ros__parameters": parameters}}, sort_keys=False))
    return out_path


def ros_environment(domain_id=None, localhost_only=True) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None else random.randint(100, 230))
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def mission_nodes(scenario_file, uav_ids, bag_path, mode="lockstep", progress=True, use_sim_time=None,
                  uav_args=(), include=("target_sim", "radar_node", "uavs", "orchestrator")) -> dict:
    """name -> (module, ROS arguments) for the nodes of a mission."""
    if use_sim_time is None:
        use_sim_time = mode == "lockstep"
    common = ["--params-file", str(scenario_file), "-p", f"mode:={mode}"]
    sim_time = ["-p", "use_sim_time:=true"] if use_sim_time else []
    nodes = {}
    if "target_sim" in include:
        nodes["target_sim"] = (NODE_MODULES["target_sim"], [*common, *sim_time])
    if "radar_node" in include:
        nodes["radar_node"] = (NODE_MODULES["radar_node"], [*common, *sim_time])
    if "uavs" in include:
        for uav_id in uav_ids:
            nodes[f"uav{uav_id}"] = (NODE_MODULES["uav_node"],
                                     ["-r", f"__ns:=/uav{uav_id}", *common, *sim_time, *uav_args])
    if "orchestrator" in include:
        nodes["orchestrator"] = (NODE_MODULES["orchestrator"],
                                 [*common, *sim_time, "-p", f"bag_path:={bag_path}",
                                  "-p", f"progress:={'true' if progress else 'false'}"])
    return nodes


class Graph:
    """Child processes, one per node, each in its own session with its log in ``log_dir``."""

    def __init__(self, log_dir, env):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.processes: dict[str, subprocess.Popen] = {}

    def start(self, nodes: dict):
        for name, (module, ros_args) in nodes.items():
            self.start_command(name, [sys.executable, "-m", module, "--ros-args", *ros_args])

    def start_command(self, name, command):
        log = open(self.log_dir / f"{name}.log", "w")
        env = dict(self.env)
        if name == "orchestrator":         # logs to its file, its progress bar to the terminal
            env["RCUTILS_LOGGING_USE_STDOUT"] = "1"
            stderr = None
        else:
            stderr = subprocess.STDOUT
        self.processes[name] = subprocess.Popen(command, stdout=log, stderr=stderr, env=env,
                                                start_new_session=True)

    def failed_early(self, ignore=()):
        """(name, code) of a child that exited with an error, if any."""
        for name, process in self.processes.items():
            if name in ignore:
                continue
            code = process.poll()
            if code not in (None, 0):
                return name, code
        return None

    def log_tail(self, name, lines=15) -> str:
        path = self.log_dir / f"{name}.log"
        return "\n".join(path.read_text().splitlines()[-lines:]) if path.exists() else ""

    def stop(self, names=None, timeout=10.0):
        """SIGINT once, then SIGKILL whatever is left after ``timeout`` seconds."""
        targets = [p for n, p in self.processes.items() if names is None or n in names]
        for process in targets:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for process in targets:
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def run_system(config, method=None, seed=None, duration=None, bag=None, progress=True,
               domain_id=None, faults=None) -> Path:
    """Run one mission through the ROS graph; returns the bag folder. Raises RuntimeError on failure."""
    from ..sim.scenario import load_scenario

    scenario = load_scenario(config, faults).with_overrides(method, seed, duration)
    if bag is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        bag = Path("bags") / f"{scenario.name}_{scenario.method}_seed{scenario.seed}_{stamp}"
    bag = Path(bag)
    if bag.exists():
        raise RuntimeError(f"{bag} exists already: choose another --bag (bags are never overwritten)")
    log_dir = bag.parent / f"{bag.name}.logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = resolved_scenario_file(config, log_dir / "scenario.yaml", method, seed, duration, faults)
    graph = Graph(log_dir, ros_environment(domain_id))
    graph.start(mission_nodes(scenario_file, [u.profile.uav_id for u in scenario.uavs], bag,
                              progress=progress))
    try:
        orchestrator = graph.processes["orchestrator"]
        lost = {f"uav{i}" for i in scenario.faults.lost_uavs}      # they die by SIGKILL on purpose
        while orchestrator.poll() is None:
            failure = graph.failed_early(ignore=lost)
            if failure is not None:
                raise RuntimeError(f"{failure[0]} exited with status {failure[1]}:\n{graph.log_tail(failure[0])}")
            time.sleep(0.1)
        if orchestrator.returncode != 0:
            raise RuntimeError(f"orchestrator exited with status {orchestrator.returncode}:\n"
                               f"{graph.log_tail('orchestrator')}")
    finally:
        graph.stop()                # Ctrl-C lands here too: the orchestrator closes the bag first
    return bag
