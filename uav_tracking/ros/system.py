"""``uav-tracking system``: the whole graph on a private ROS domain.

The nodes (target_sim, radar_node, orchestrator, and per UAV a uav_node and its vehicle_sim) run
in one child process (:mod:`.host`; lockstep's default) or one child each (``per-node``; real
time's default), each child in its own session so that a Ctrl-C reaches it exactly once, through
this launcher. The orchestrator waits for discovery, runs the mission (lockstep, or real time on a
free-running /clock), closes the bag and announces the end on ``mission/end``, on which every
node exits; the launcher then stops any node left and returns the bag's path. With a namespace
the whole team lives under it and its /clock is remapped there.

No child outlives the launcher: each asks the kernel for SIGTERM when the launcher ends
(``PR_SET_PDEATHSIG``, so even a SIGKILL of the launcher ends them, the orchestrator closing its
bag), and a SIGTERM or SIGHUP to the launcher stops the graph as Ctrl-C does.

The ROS domain is chosen so that no other ``system`` of this machine uses it: each run holds an
exclusive lock (``flock``) on ``DOMAIN_LOCK_DIR/<id>.lock`` for its life (the children inherit
it, so it is released when the last process of the run ends, however it ends).

Over 400 lines because starting the graph, supervising it and ending it (the children, their
logs, the domain and the bag's name) are one job, which the launcher does from start to end.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import tempfile
import time

from ..sim.processes import parent_death_preexec, signals_raise, stops_held
from ..sim.rcl_yaml import dump_parameters, rcl_text
from . import topics, watchdog

PROCESS_LAYOUTS = ("one", "per-node")     # every node in one process (the default), or each in its own
CONTAINER = "mission"                     # the one process's name (its log: <bag>.logs/mission.log)
# Every node: its role -> (its module, run as ``python -m``; its class, which :mod:`.host` builds).
NODES = {
    "target_sim": ("uav_tracking.ros.target_sim", "TargetSimNode"),
    "radar_node": ("uav_tracking.ros.radar_node", "RadarNode"),
    "orchestrator": ("uav_tracking.ros.orchestrator", "OrchestratorNode"),
    "uav_node": ("uav_tracking.ros.uav_node", "UavNode"),
    "vehicle_sim": ("uav_tracking.ros.vehicle_sim", "VehicleSimNode"),
}
NODE_MODULES = {role: module for role, (module, _) in NODES.items()}


def resolved_scenario_file(config, out_path, method=None, seed=None, duration=None, faults=None,
                           settings=()) -> Path:
    """Write the scenario with the command line's overrides applied, as a parameters file."""
    from ..sim.scenario import read_scenario_parameters

    parameters, _ = read_scenario_parameters(config, faults, settings)
    return write_scenario_file(parameters, out_path, method, seed, duration)


def write_scenario_file(parameters: dict, out_path, method=None, seed=None, duration=None) -> Path:
    """Write scenario ``parameters`` with --method, --seed and --duration applied, as the nodes'
    parameters file."""
    parameters = dict(parameters)
    if method is not None:
        parameters["method"] = method
    if seed is not None:
        parameters["seed"] = int(seed)
    if duration is not None:
        parameters["duration"] = float(duration)
    out_path = Path(out_path)
    out_path.write_text(dump_parameters({"/**": {"ros__parameters": parameters}}))
    return out_path


DOMAIN_POOL = range(100, 231)          # the default domains (ROS_DOMAIN_ID)
MAX_DOMAIN_ID = 232                     # the largest id Fast DDS's default port mapping allows
DOMAIN_START_VARIABLE = "UAV_TRACKING_DOMAIN_START"   # first domain to try (else a random one)
DOMAIN_LOCK_DIR = Path("/tmp") / "uav_tracking-domains"   # machine-wide: not TMPDIR, which differs per run


class DomainClaim:
    """An exclusive hold on a ROS domain id among the ``system`` runs of this machine.

    ``fd`` is the locked file's descriptor; the hold lasts while any process has it open (pass
    it to the children to keep the domain until the last of them ends).
    """

    def __init__(self, domain_id: int, fd: int):
        self.domain_id = domain_id
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def _lock_domain(domain_id: int, namespace: str = ""):
    """The descriptor of ``DOMAIN_LOCK_DIR/<id>[<namespace>].lock`` locked exclusively, or None if
    held: two runs in different namespaces see none of each other's topics, so they may share a
    domain."""
    DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    try:
        DOMAIN_LOCK_DIR.chmod(0o1777)           # shared by every user of the machine
    except OSError:
        pass                                    # made by another user: already shared
    path = DOMAIN_LOCK_DIR / f"{domain_id}{namespace.replace('/', '_')}.lock"
    fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def claim_domain(domain_id=None, namespace: str = "") -> DomainClaim:
    """Hold a ROS domain no other ``system`` of this machine holds.

    With ``domain_id`` that one (a ConfigError if out of range or held); otherwise the first
    free one of :data:`DOMAIN_POOL`, starting at a random id, or at ``$UAV_TRACKING_DOMAIN_START``
    if set (a hook for tests: two runs started with the same value end on different domains).
    """
    from ..sim.scenario import ConfigError

    if domain_id is not None:
        if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= MAX_DOMAIN_ID:
            raise ConfigError(f"--domain-id: must be an integer in 0..{MAX_DOMAIN_ID}, got {domain_id!r}")
        fd = _lock_domain(domain_id, namespace)
        if fd is None:
            raise ConfigError(f"--domain-id: ROS domain {domain_id} is in use by another "
                              f"`uav-tracking system` on this machine{' in ' + namespace if namespace else ''} "
                              "(a run in another --namespace may share it)")
        return DomainClaim(domain_id, fd)
    start = os.environ.get(DOMAIN_START_VARIABLE)
    if start is None:
        first = random.choice(DOMAIN_POOL)
    else:
        try:
            first = int(start)
        except ValueError:
            first = None
        if first not in DOMAIN_POOL:
            raise ConfigError(f"${DOMAIN_START_VARIABLE}: must be an integer in "
                              f"{DOMAIN_POOL.start}..{DOMAIN_POOL.stop - 1}, got {start!r}")
    offset = first - DOMAIN_POOL.start
    for index in range(len(DOMAIN_POOL)):
        candidate = DOMAIN_POOL[(offset + index) % len(DOMAIN_POOL)]
        fd = _lock_domain(candidate, namespace)
        if fd is not None:
            return DomainClaim(candidate, fd)
    raise RuntimeError(f"every ROS domain {DOMAIN_POOL.start}-{DOMAIN_POOL.stop - 1} is held by another "
                       "`uav-tracking system` on this machine; pass --domain-id")


def ros_environment(domain_id=None, localhost_only=True) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None else random.randint(100, 230))
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    env["PYTHONUNBUFFERED"] = "1"
    return env


WALL_TIME_START_DELAY_S = 5    # wall time: the mission starts this long after the launch (the nodes' start-up)


def mission_nodes(scenario_file, uav_ids, bag_path, mode="lockstep", progress=True, use_sim_time=None,
                  uav_args=(), include=("target_sim", "radar_node", "uavs", "vehicles", "orchestrator"),
                  compression=None, namespace="", rate=1.0, mission_start=None) -> dict:
    """name -> (module, ROS arguments) for the nodes of a mission (``compression``: the bag's,
    the orchestrator's default if None).

    ``namespace`` (e.g. ``/team_a``): the ground nodes run in it, each UAV's ``uav_node`` and
    ``vehicle_sim`` in ``<namespace>/uav<N>``, and /clock is remapped to ``<namespace>/clock`` so
    that two missions share a domain. Real time (``mode`` realtime): the orchestrator publishes
    /clock at ``rate`` times real time and every node runs on it (``rate`` 0: wall time, every
    node given ``mission_start``, the mission's t = 0 in whole epoch seconds: if None,
    ``WALL_TIME_START_DELAY_S`` after now, the nodes' start-up).
    """
    if use_sim_time is None:
        use_sim_time = mode == "lockstep" or rate > 0.0
    common = ["--params-file", str(scenario_file), "-p", f"mode:={mode}"]
    if not use_sim_time:            # wall time: one t = 0 for the whole mission (its fault times count from it)
        start = int(time.time()) + WALL_TIME_START_DELAY_S if mission_start is None else int(mission_start)
        common += ["-p", f"{topics.MISSION_START}:={start}"]
    if namespace:
        common += ["-r", f"/clock:={namespace}/clock"]
    ground = ["-r", f"__ns:={namespace}"] if namespace else []
    sim_time = ["-p", "use_sim_time:=true"] if use_sim_time else []
    nodes = {}
    if "target_sim" in include:
        nodes["target_sim"] = (NODE_MODULES["target_sim"], [*ground, *common, *sim_time])
    if "radar_node" in include:
        nodes["radar_node"] = (NODE_MODULES["radar_node"], [*ground, *common, *sim_time])
    for uav_id in uav_ids:
        if "vehicles" in include:
            nodes[f"vehicle{uav_id}"] = (NODE_MODULES["vehicle_sim"],
                                         ["-r", f"__ns:={namespace}/uav{uav_id}", *common, *sim_time])
        if "uavs" in include:
            nodes[f"uav{uav_id}"] = (NODE_MODULES["uav_node"],
                                     ["-r", f"__ns:={namespace}/uav{uav_id}", *common, *sim_time, *uav_args])
    if "orchestrator" in include:
        nodes["orchestrator"] = (NODE_MODULES["orchestrator"],
                                 [*ground, *common, *sim_time, "-p", f"bag_path:={rcl_text(str(bag_path))}",
                                  "-p", f"clock_rate:={float(rate) if mode == 'realtime' else 1.0!r}",
                                  "-p", f"progress:={'true' if progress else 'false'}",
                                  *(["-p", f"bag_compression:={compression}"] if compression else [])])
    return nodes


class Graph:
    """Child processes (one per node, or one hosting them all), each in its own session with its
    log in ``log_dir``.

    Each child gets SIGTERM from the kernel when the thread that started it ends (start them
    from the main thread); ``keep_fds`` are descriptors the children inherit (a domain lock).
    """

    def __init__(self, log_dir, env, keep_fds=()):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.keep_fds = tuple(keep_fds)
        self.processes: dict[str, subprocess.Popen] = {}

    def start(self, nodes: dict):
        for name, (module, ros_args) in nodes.items():
            self.start_command(name, [sys.executable, "-m", module, "--ros-args", *ros_args])

    def start_container(self, nodes: dict, name: str = CONTAINER):
        """``nodes`` (as :meth:`start` takes them) in one process (:mod:`.host`), its nodes
        file and log in ``log_dir``."""
        roles = {module: role for role, module in NODE_MODULES.items()}
        listing = self.log_dir / f"{name}.nodes.json"
        listing.write_text(json.dumps([{"name": node, "role": roles[module], "ros_args": list(ros_args)}
                                       for node, (module, ros_args) in nodes.items()], indent=1))
        self.start_command(name, [sys.executable, "-m", "uav_tracking.ros.host", str(listing)])

    def start_command(self, name, command):
        log = open(self.log_path(name), "w")
        env = dict(self.env)
        if name in ("orchestrator", CONTAINER):    # logs to its file, the progress bar to the terminal
            env["RCUTILS_LOGGING_USE_STDOUT"] = "1"
            stderr = None
        else:
            stderr = subprocess.STDOUT
        with log, stops_held():
            self.processes[name] = subprocess.Popen(command, stdout=log, stderr=stderr, env=env,
                                                    start_new_session=True, pass_fds=self.keep_fds,
                                                    preexec_fn=parent_death_preexec(signal.SIGTERM))

    def failed_early(self, killed=()):
        """(name, code) of a child that exited with an error, if any (a child of ``killed`` may end
        by SIGKILL: a lost UAV kills itself so; any other error of it is a failure)."""
        for name, process in self.processes.items():
            code = process.poll()           # a deadline's end after the end heard: not a failure
            if code == -signal.SIGALRM and watchdog.END_HEARD in self.log_tail(name, 10_000):
                continue
            if code not in (None, 0) and not (name in killed and code == -signal.SIGKILL):
                return name, code
        return None

    def log_path(self, name) -> Path:
        return self.log_dir / f"{name}.log"

    def log_tail(self, name, lines=15) -> str:
        path = self.log_path(name)
        return "\n".join(path.read_text().splitlines()[-lines:]) if path.exists() else ""

    def wait_for_exit(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for every child to end by itself; True if they all did."""
        deadline = time.monotonic() + timeout
        while any(process.poll() is None for process in self.processes.values()):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def stop(self, names=None, timeout=10.0):
        """SIGTERM once, then SIGKILL whatever is left after ``timeout`` seconds. A node stops in
        order on SIGTERM as on SIGINT; one still importing ends at once, where SIGINT's
        KeyboardInterrupt printed a traceback from inside ``import rclpy``."""
        targets = [p for n, p in self.processes.items() if names is None or n in names]
        for process in targets:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for process in targets:
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def claim_default_bag(scenario, stamp=None) -> Path:
    """``bags/<scenario>_<method>_seed<N>_<YYYYmmdd-HHMMSS>``, made unique on this machine.

    The claim is the atomic creation of the bag's ``.logs`` folder: a run that finds the name
    taken (another run started in the same second) adds ``-2``, ``-3``, ... to it.
    """
    stamp = stamp or time.strftime("%Y%m%d-%H%M%S")
    base = f"{scenario.name}_{scenario.method}_seed{scenario.seed}_{stamp}"
    folder = Path("bags")
    folder.mkdir(parents=True, exist_ok=True)
    for attempt in range(1, 10_000):
        bag = folder / (base if attempt == 1 else f"{base}-{attempt}")
        if bag.exists():
            continue
        try:
            (folder / f"{bag.name}.logs").mkdir()
        except FileExistsError:
            continue
        return bag
    raise RuntimeError(f"{folder / base}: no free bag name")


def default_layout(mode: str) -> str:
    """Lockstep's nodes share one process (the barrier makes the layout irrelevant to the numbers,
    and one process costs about half the CPU); real time's run a process each, as deployed, so
    that no node's work delays another's timers."""
    return "one" if mode == "lockstep" else "per-node"


def run_system(config, method=None, seed=None, duration=None, bag=None, progress=True,
               domain_id=None, faults=None, announce=None, settings=(), compression=None,
               mode="lockstep", rate=1.0, namespace="", processes=None) -> Path:
    """Run one mission through the ROS graph; returns the bag folder. Raises RuntimeError on failure.

    ``domain_id`` None: a free domain of :data:`DOMAIN_POOL` (see :func:`claim_domain`);
    ``announce(domain_id, bag)`` is called once both are chosen. ``processes``: "one" hosts every
    node in one process (:mod:`.host`), "per-node" starts a process per node; None: "one" in
    lockstep, "per-node" in real time (:func:`default_layout`). A SIGTERM or SIGHUP stops the
    graph as Ctrl-C does (the bag is closed) and raises
    :class:`~uav_tracking.sim.processes.Terminated`.
    """
    from ..sim.scenario import read_scenario_parameters, scenario_from_parameters
    from ..sim.target import make_target

    parameters, source = read_scenario_parameters(config, faults, settings)     # the nodes read a copy
    scenario = scenario_from_parameters(parameters, source).with_overrides(method, seed, duration)
    make_target(scenario)              # a bad trajectory file: a ConfigError before any node or bag
    with contextlib.ExitStack() as inputs, signals_raise():
        parameters = _readable_by_the_nodes(scenario, parameters, inputs)
        claim = claim_domain(domain_id, namespace)
        try:
            if bag is None:
                bag = claim_default_bag(scenario)
            bag = Path(bag)
            if bag.exists():
                raise RuntimeError(f"{bag} exists already: choose another --bag (bags are never overwritten)")
            log_dir = bag.parent / f"{bag.name}.logs"
            log_dir.mkdir(parents=True, exist_ok=True)
            if announce is not None:
                announce(claim.domain_id, bag)
            scenario_file = write_scenario_file(parameters, log_dir / "scenario.yaml", method, seed, duration)
            graph = Graph(log_dir, ros_environment(claim.domain_id), keep_fds=(claim.fd,))
            try:
                nodes = mission_nodes(scenario_file, [u.profile.uav_id for u in scenario.uavs], bag,
                                      progress=progress, compression=compression, namespace=namespace,
                                      mode=mode, rate=rate)
                if (processes or default_layout(mode)) == "one":
                    graph.start_container(nodes)
                else:
                    graph.start(nodes)
                _supervise(graph, scenario)
                graph.wait_for_exit(5.0)    # the nodes exit by themselves on /mission/end
            finally:
                graph.stop()                # Ctrl-C, SIGTERM, SIGHUP land here too: the orchestrator closes the bag
                watchdog.report_deadline_ends(graph, on_terminal=("orchestrator", CONTAINER))
        finally:
            claim.release()
    return bag


def _readable_by_the_nodes(scenario, parameters: dict, inputs: contextlib.ExitStack) -> dict:
    """The parameters, a recorded target's trajectory given as a pipe (``/dev/stdin``, ``<(...)``)
    or as a descriptor of this process (``/dev/fd/3``) replaced by a copy in a temporary folder
    that ``inputs`` removes (made only then: a SIGKILL leaves nothing of the other runs): this
    process has read it (and keeps what a pipe gave), the nodes, in other processes, cannot."""
    from ..sim.scenario import read_text_file
    from ..sim.trajectory import MAX_PLT_BYTES

    path = None if scenario.target_trajectory is None else scenario.target_trajectory[0]
    descriptor = str(path).startswith(("/dev/fd/", "/proc/self/fd/"))     # this process's own: not the nodes'
    if path is None or (Path(path).is_file() and not descriptor):
        return parameters
    copy = Path(inputs.enter_context(tempfile.TemporaryDirectory(prefix="uav_tracking-inputs-"))) / "trajectory.plt"
    copy.write_text(read_text_file(path, max_bytes=MAX_PLT_BYTES), encoding="utf-8")
    return {**parameters, "target": {**parameters["target"], "trajectory_file": str(copy)}}


def _supervise(graph: Graph, scenario) -> None:
    """Wait for the orchestrator's end; RuntimeError if it or another node fails."""
    name = "orchestrator" if "orchestrator" in graph.processes else CONTAINER
    orchestrator = graph.processes[name]
    lost = {f"uav{i}" for i in scenario.faults.lost_uavs}      # they die by SIGKILL on purpose
    while orchestrator.poll() is None:
        failure = graph.failed_early(killed=lost)
        if failure is not None:
            raise RuntimeError(f"{failure[0]} exited with status {failure[1]}:\n{graph.log_tail(failure[0])}")
        time.sleep(0.1)
    if orchestrator.returncode != 0:
        where = " (its error is on stderr above)" if name == CONTAINER else ""
        raise RuntimeError(f"{name} exited with status {orchestrator.returncode}{where}:\n{graph.log_tail(name)}")
