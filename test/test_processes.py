"""No process of a run outlives it, whatever ends it; concurrent `system` runs never share a ROS
domain or a bag.

The signal tests start the command, record every descendant process (by PID and start time, from
/proc, while the parent is alive), send SIGTERM, SIGHUP or SIGKILL, and assert that none of them
is alive 5 s after the parent ended. After SIGTERM or SIGHUP the bag of `system` is complete
(closed by the orchestrator) and `analyze` reads it.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time

import pytest

from conftest import CONFIG, ROOT, signals_as_default

CLI = [sys.executable, "-m", "uav_tracking.cli"]
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; PR_SET_PDEATHSIG is Linux")


def _stat(pid: int):
    """(parent pid, state, start time in clock ticks) of a process, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()        # after "pid (comm) "
    return int(fields[1]), fields[0], int(fields[19])


def descendants(pid: int) -> dict[int, int]:
    """{pid: start time} of every descendant of ``pid`` (children, recursively)."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = _stat(int(entry))
            if stat is not None:
                parents[int(entry)] = stat
    out, frontier = {}, [pid]
    while frontier:
        current = frontier.pop()
        for child, (parent, _, started) in parents.items():
            if parent == current and child not in out:
                out[child] = started
                frontier.append(child)
    return out


def survivors(processes: dict[int, int]) -> list[int]:
    """The PIDs of ``processes`` still running (same start time, not a zombie)."""
    alive = []
    for pid, started in processes.items():
        stat = _stat(pid)
        if stat is not None and stat[2] == started and stat[1] != "Z":
            alive.append(pid)
    return alive


def wait_for(condition, timeout: float, what: str, process=None):
    deadline = time.monotonic() + timeout
    while not condition():
        if process is not None and process.poll() is not None:
            raise AssertionError(f"the command ended (status {process.returncode}) before {what}")
        assert time.monotonic() < deadline, f"timed out after {timeout:.0f} s waiting for {what}"
        time.sleep(0.05)


def end_and_check(process, processes: dict[int, int], signum: int) -> None:
    """Send ``signum``; the parent ends within 30 s and every recorded descendant within 5 s of it."""
    process.send_signal(signum)
    process.wait(timeout=30)
    ended = time.monotonic()
    while survivors(processes) and time.monotonic() - ended < 5.0:
        time.sleep(0.05)
    left = survivors(processes)
    for pid in left:                     # do not leave them to the next test
        os.kill(pid, signal.SIGKILL)
    assert left == [], f"{len(left)} of {len(processes)} processes survived {signal.Signals(signum).name}"


LAYOUTS = [("one", "mission.log", 1),              # every node in one process
           ("per-node", "orchestrator.log", 7)]      # target_sim, radar_node, orchestrator, 2 x (uav, vehicle)


@pytest.mark.parametrize("processes, log_name, n_processes", LAYOUTS)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGKILL])
def test_system_leaves_no_process_alive_and_a_readable_bag(tmp_path, signum, processes, log_name, n_processes):
    bag = tmp_path / "bag"
    process = subprocess.Popen([*CLI, "system", "--config", str(CONFIG / "paper_2uav.yaml"), "--duration", "1000",
                                "--bag", str(bag), "--processes", processes], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, preexec_fn=signals_as_default)
    log = tmp_path / "bag.logs" / log_name
    try:
        wait_for(lambda: log.exists() and "starting" in log.read_text(), 120, "the mission to start", process)
        time.sleep(1.0)
        processes = descendants(process.pid)
        assert len(processes) >= n_processes
        end_and_check(process, processes, signum)
    finally:
        if process.poll() is None:
            process.kill()
        _, stderr = process.communicate(timeout=30)
    if signum == signal.SIGKILL:
        assert process.returncode == -signal.SIGKILL
    else:
        assert process.returncode == 128 + signum, stderr[-2000:]
        assert f"stopped by {signal.Signals(signum).name}" in stderr and "Traceback" not in stderr
    # The orchestrator closed the bag (after SIGKILL of the launcher too: the kernel sent it SIGTERM).
    assert (bag / "metadata.yaml").exists()
    analyze = subprocess.run([*CLI, "analyze", str(bag)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert analyze.returncode == 0, analyze.stderr[-2000:]
    assert "arrival" in analyze.stdout


@pytest.mark.parametrize("command,signum", [
    (["experiment", "table2", "--runs", "4", "--workers", "2"], signal.SIGTERM),
    (["experiment", "table2", "--runs", "4", "--workers", "2"], signal.SIGHUP),
    (["experiment", "table2", "--runs", "4", "--workers", "2"], signal.SIGKILL),
    (["montecarlo", "--config", str(CONFIG / "paper_2uav.yaml"), "--runs", "4", "--workers", "2"], signal.SIGTERM),
    # A Dask LocalCluster: its two worker processes (and multiprocessing's resource tracker).
    (["montecarlo", "--config", str(CONFIG / "paper_2uav.yaml"), "--runs", "4", "--scheduler", "local"],
     signal.SIGKILL),
    (["experiment", "table2", "--runs", "4", "--workers", "2", "--scheduler", "local"], signal.SIGTERM),
])
def test_pool_workers_never_outlive_the_parent(tmp_path, command, signum):
    if command[0] == "experiment":
        command = [*command, "--out", str(tmp_path / "out")]
    process = subprocess.Popen([*CLI, *command], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=signals_as_default)
    try:
        wanted = 3 if "--scheduler" in command else 2
        wait_for(lambda: len(descendants(process.pid)) >= wanted, 60, "two pool workers", process)
        if "--scheduler" in command:
            time.sleep(2.0)                  # the workers at work (past their start-up and preload)
        processes = descendants(process.pid)
        end_and_check(process, processes, signum)
    finally:
        if process.poll() is None:
            process.kill()
        _, stderr = process.communicate(timeout=30)
    assert process.returncode != 0
    if signum != signal.SIGKILL:
        assert "Traceback" not in stderr, stderr[-2000:]


def _system(tmp_path, name, seed, env):
    """Start a 30 s `system` run in the background; (process, its json, its trace)."""
    json_path, trace = tmp_path / f"{name}.json", tmp_path / f"{name}.csv"
    process = subprocess.Popen([*CLI, "system", "--config", str(CONFIG / "paper_2uav.yaml"), "--seed", str(seed),
                                "--duration", "30", "--bag", str(tmp_path / name), "--json", str(json_path),
                                "--trace", str(trace)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    return process, json_path, trace


def _finish(process):
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 0, stderr[-2000:]
    domains = [line for line in stderr.splitlines() if "ROS domain" in line]
    assert len(domains) == 1, stderr[-2000:]
    return int(domains[0].split("ROS domain ")[1].split(";")[0])


def _without_timings(json_path):
    metrics = json.loads(Path(json_path).read_text())
    metrics.pop("solve_time_ms")
    return metrics


def test_concurrent_systems_forced_onto_one_domain_take_different_ones_and_equal_their_solo_runs(tmp_path):
    env = dict(os.environ, UAV_TRACKING_DOMAIN_START="150")
    # Two runs started together with the same first choice (different seeds, so mixed data would show).
    first, second = _system(tmp_path, "a", 1, env), _system(tmp_path, "b", 2, env)
    domains = {_finish(first[0]), _finish(second[0])}
    assert len(domains) == 2, f"both runs used ROS domain {domains}"
    # Each equals its run alone, bit for bit (the trace; the metrics but for the planner's wall times).
    for concurrent, seed in ((first, 1), (second, 2)):
        solo = _system(tmp_path, f"solo{seed}", seed, env)
        _finish(solo[0])
        assert Path(concurrent[2]).read_bytes() == Path(solo[2]).read_bytes()
        assert _without_timings(concurrent[1]) == _without_timings(solo[1])


def test_a_held_domain_is_not_chosen_and_an_explicit_one_is_refused_while_held(monkeypatch, tmp_path):
    from uav_tracking.ros import system
    from uav_tracking.sim.scenario import ConfigError

    monkeypatch.setattr(system, "DOMAIN_LOCK_DIR", tmp_path / "locks")
    monkeypatch.setenv(system.DOMAIN_START_VARIABLE, "230")
    held = system.claim_domain()
    try:
        assert held.domain_id == 230
        other = system.claim_domain()            # 230 is held: wraps around to the pool's first
        assert other.domain_id == 100
        other.release()
        with pytest.raises(ConfigError, match="--domain-id: ROS domain 230 is in use"):
            system.claim_domain(230)
        for bad in (-1, 233, True):
            with pytest.raises(ConfigError, match="--domain-id: must be an integer in 0..232"):
                system.claim_domain(bad)
        # A lock is released with its holder, whatever ends it: a child holding it is SIGKILLed.
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], pass_fds=(held.fd,))
        held.release()
        with pytest.raises(ConfigError):
            system.claim_domain(230)             # the child still holds it
        child.kill()
        child.wait()
        system.claim_domain(230).release()
    finally:
        held.release()


def test_domain_id_out_of_range_exits_2_with_one_line():
    result = subprocess.run([*CLI, "system", "--config", str(CONFIG / "paper_2uav.yaml"), "--domain-id", "233"],
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "uav-tracking: error: --domain-id: must be an integer in 0..232, got 233"]


def test_two_default_bags_claimed_in_the_same_second_differ(monkeypatch, tmp_path):
    from uav_tracking.ros.system import claim_default_bag
    from uav_tracking.sim.scenario import load_scenario

    monkeypatch.chdir(tmp_path)
    scenario = load_scenario(CONFIG / "paper_2uav.yaml")
    first = claim_default_bag(scenario, stamp="20260101-120000")
    second = claim_default_bag(scenario, stamp="20260101-120000")
    assert first != second
    assert first.name == "paper_2uav_mpc_seed1_20260101-120000" and second.name == f"{first.name}-2"
    assert (tmp_path / "bags" / f"{first.name}.logs").is_dir() and (tmp_path / "bags" / f"{second.name}.logs").is_dir()


def test_an_interrupted_real_time_mission_says_how_far_it_got_and_leaves_no_process(tmp_path):
    """In real time the orchestrator's step follows the clock (it stayed at 0: "interrupted at
    step 0 of 600" however far the mission had run)."""
    bag = tmp_path / "bag"
    process = subprocess.Popen([*CLI, "system", "--config", str(CONFIG / "paper_2uav.yaml"), "--duration", "300",
                                "--mode", "realtime", "--rate", "10", "--bag", str(bag)], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=signals_as_default)
    log = tmp_path / "bag.logs" / "orchestrator.log"          # real time: a process per node
    try:
        wait_for(lambda: log.exists() and "starting" in log.read_text(), 120, "the mission to start", process)
        time.sleep(3.0)                                    # 30 s of mission at 10x: 60 steps
        end_and_check(process, descendants(process.pid), signal.SIGTERM)
    finally:
        if process.poll() is None:
            process.kill()
        process.communicate(timeout=30)
    steps = re.findall(r"interrupted at step (\d+) of 600", log.read_text())
    assert steps and 20 <= int(steps[0]) < 600, log.read_text()[-2000:]


def test_the_supervisor_forgives_a_lost_uav_its_sigkill_and_nothing_else(tmp_path):
    """A UAV of faults.lost_uavs ends by SIGKILL on purpose; any other error of it (a traceback
    before its loss time) fails the run, as any node's does (it used to be ignored)."""
    from uav_tracking.ros.system import Graph

    graph = Graph(tmp_path, dict(os.environ))
    graph.start_command("uav2", [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"])
    assert graph.wait_for_exit(30)
    assert graph.failed_early(killed={"uav2"}) is None and graph.failed_early() == ("uav2", -signal.SIGKILL)
    graph.start_command("uav3", [sys.executable, "-c", "raise SystemExit(1)"])
    assert graph.wait_for_exit(30)
    assert graph.failed_early(killed={"uav2", "uav3"}) == ("uav3", 1)


def test_a_child_its_deadline_ended_after_the_end_is_named_and_fails_no_run_but_others_do(tmp_path, capsys):
    """A node process ended by its own deadline (SIGALRM) once it heard the mission's end does not
    fail the run, and once the graph is stopped system names it and where it wrote its tracebacks.
    One so ended without having heard the end (it failed, then hung at its exit), and a stuck
    orchestrator, are failures."""
    from uav_tracking.ros import watchdog
    from uav_tracking.ros.system import Graph, _supervise
    from uav_tracking.sim.scenario import load_scenario

    alarm = "import os, signal; os.kill(os.getpid(), signal.SIGALRM)"
    graph = Graph(tmp_path, dict(os.environ))
    graph.start_command("vehicle1", [sys.executable, "-c", f"print({watchdog.END_HEARD!r}, flush=True); {alarm}"])
    graph.start_command("uav1", [sys.executable, "-c", "pass"])
    assert graph.wait_for_exit(30)
    assert graph.failed_early() is None
    graph.start_command("vehicle2", [sys.executable, "-c", alarm])
    assert graph.wait_for_exit(30)
    assert graph.failed_early() == ("vehicle2", -signal.SIGALRM)
    watchdog.report_deadline_ends(graph, on_terminal=("vehicle2",))
    warning = capsys.readouterr().err
    assert f"vehicle1 did not exit in time and was ended by its deadline (where it was: its threads' " \
           f"tracebacks in {tmp_path / 'vehicle1.log'}" in warning, warning
    assert "vehicle2 did not exit in time" in warning and "tracebacks on stderr above" in warning, warning
    assert "uav1" not in warning
    stuck = Graph(tmp_path / "stuck", dict(os.environ))
    stuck.start_command("orchestrator", [sys.executable, "-c", f"print('bag closed: 3 messages', flush=True); {alarm}"])
    with pytest.raises(RuntimeError, match=f"orchestrator exited with status {-signal.SIGALRM}"):
        _supervise(stuck, load_scenario(CONFIG / "paper_2uav.yaml"))


def test_a_signal_ignored_on_entry_stays_ignored_and_the_others_raise():
    """Under nohup (SIGHUP ignored) a hangup must not stop a mission: signals_raise leaves an
    ignored signal as it is, and still turns SIGTERM into Terminated."""
    from uav_tracking.sim.processes import Terminated, signals_raise

    before = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with signals_raise():
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)              # ignored: nothing happens
            with pytest.raises(Terminated):
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(1.0)
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, before)


def test_the_domain_locks_are_machine_wide_whatever_tmpdir_says(tmp_path):
    """Two runs with different TMPDIRs held their locks in different folders, so both could take
    the same ROS domain; the folder is /tmp's whatever TMPDIR says."""
    show = [sys.executable, "-c", "from uav_tracking.ros import system; print(system.DOMAIN_LOCK_DIR)"]
    folders = {subprocess.run(show, capture_output=True, text=True, cwd=ROOT, check=True,
                              env=dict(os.environ, TMPDIR=str(where))).stdout.strip()
               for where in (tmp_path, "/tmp")}
    assert folders == {"/tmp/uav_tracking-domains"}


def test_killing_a_pool_ends_its_management_thread_before_the_stop_propagates():
    """A SIGTERM to `montecarlo` once printed "OSError: Bad file descriptor" from CPython's exit
    hook for process pools (CI, 2026-12-15): the pool's management thread was still closing the
    wakeup pipe the hook writes to. _kill_workers now joins that thread, so at exit the pipe is
    closed already and the hook skips it."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from uav_tracking.sim.montecarlo import _init_worker, _kill_workers

    pool = ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork"),
                               initializer=_init_worker, initargs=(os.getpid(),))
    futures = [pool.submit(time.sleep, 30) for _ in range(4)]
    workers = list(pool._processes.values())
    manager = pool._executor_manager_thread
    assert manager.is_alive()
    _kill_workers(pool)
    assert not manager.is_alive()
    assert not any(worker.is_alive() for worker in workers)
    assert all(future.done() for future in futures)


_STOP_IN_FORK_HOOK = []          # armed by the test below: the next fork's parent-side hook sends the signal


def _stop_inside_a_fork_hook():
    if _STOP_IN_FORK_HOOK:
        os.kill(os.getpid(), _STOP_IN_FORK_HOOK.pop())
        time.sleep(0.05)                              # Python code: where the handler's exception is raised


os.register_at_fork(after_in_parent=_stop_inside_a_fork_hook)


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGTERM])
def test_a_stop_that_arrives_while_a_child_forks_still_stops_the_run(tmp_path, signum):
    """A SIGHUP 0.6 s into `system` raised Terminated inside logging's at-fork hook, where Python
    prints and drops it ("Exception ignored in: <function _releaseLock>"): the stop was lost, and
    the mission ran to its end and exited 0. The graph's fork now notes a stop and raises it again
    after the fork; the child, once it execs, ends on SIGTERM at once, as it should. (Masking the
    signals passed alone and failed after any test with rclpy in this process: its threads took
    the signal, and Python ran the handler in the hook all the same.)"""
    from uav_tracking.ros.system import Graph
    from uav_tracking.sim.processes import Terminated, signals_raise

    graph = Graph(tmp_path, dict(os.environ))
    with pytest.raises(Terminated) as stop:
        with signals_raise():
            _STOP_IN_FORK_HOOK.append(signum)
            graph.start_command("uav2", [sys.executable, "-c", "import time; time.sleep(30)"])
            time.sleep(1.0)                           # the stop must have been raised by now
    assert stop.value.signum == signum
    child = graph.processes["uav2"]
    child.send_signal(signal.SIGTERM)                 # the child's stop signals are not blocked
    assert child.wait(10) == -signal.SIGTERM


def test_a_stop_that_arrives_while_the_pool_forks_still_stops_the_runs():
    from uav_tracking.sim.montecarlo import run_montecarlo
    from uav_tracking.sim.processes import Terminated
    from uav_tracking.sim.scenario import load_scenario

    scenario = load_scenario(CONFIG / "paper_2uav.yaml").with_overrides(duration=60.0)
    started = time.monotonic()
    _STOP_IN_FORK_HOOK.append(signal.SIGTERM)
    with pytest.raises(Terminated):
        run_montecarlo(scenario, range(1, 9), workers=2)
    assert not _STOP_IN_FORK_HOOK and time.monotonic() - started < 20   # not after the eight runs


@pytest.mark.parametrize("delay", [0.6, 0.9, 1.3])
@pytest.mark.parametrize("processes", ["one", "per-node"])
def test_a_stop_in_the_first_second_is_clean_and_says_what_was_recorded(tmp_path, delay, processes):
    """Ctrl-C 0.57-1.4 s into `system` printed a KeyboardInterrupt traceback from a child still
    importing rclpy (the launcher stopped its children with SIGINT; now SIGTERM, which a node takes
    as SIGINT once it runs), and the last line named a bag that did not exist yet."""
    bag = tmp_path / "bag"
    process = subprocess.Popen([*CLI, "system", "--config", str(CONFIG / "paper_2uav.yaml"), "--duration", "100",
                                "--bag", str(bag), "--processes", processes], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, preexec_fn=signals_as_default)
    time.sleep(delay)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr[-2000:]
    logs = {path.name: path.read_text() for path in (tmp_path / "bag.logs").glob("*.log")}
    assert "Traceback" not in stderr and not [name for name, text in logs.items() if "Traceback" in text], \
        (stderr, {name: text[-1500:] for name, text in logs.items() if "Traceback" in text})
    last = stderr.strip().splitlines()[-1]
    if (bag / "metadata.yaml").exists():
        assert last == f"uav-tracking: interrupted; the bag so far: {bag}"
    elif bag.exists():
        assert last == f"uav-tracking: interrupted; the bag {bag} was not closed: uav-tracking bag-repair {bag}"
    elif (tmp_path / "bag.logs").exists():
        assert last == f"uav-tracking: interrupted; stopped before the recording began: no bag, the nodes' logs " \
                       f"in {bag}.logs"
    else:                                            # a loaded machine: still reading the scenario
        assert last == "uav-tracking: interrupted; stopped before the mission started: nothing was written"
    assert not descendants(process.pid)


@pytest.mark.parametrize("forget", [False, True])
def test_a_handled_interrupt_from_exec_ends_with_the_chosen_status(tmp_path, forget):
    """Under `python -m`, CPython ends a process by SIGINT when a KeyboardInterrupt was raised
    inside exec() of a string, even one the code caught (a Ctrl-C 0.4 s into `system`, while
    rosbags' type store built dataclasses: exit -2, not 130, 11 of 40 tries). forget_interrupt
    clears that; the CLI's main calls it on every return."""
    (tmp_path / "handled.py").write_text(
        "import sys\n"
        "from uav_tracking.sim.processes import forget_interrupt\n"
        "try:\n"
        "    exec('raise KeyboardInterrupt')\n"
        "except KeyboardInterrupt:\n"
        "    pass\n"
        f"{'forget_interrupt()' if forget else 'pass'}\n"
        "sys.exit(130)\n")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    done = subprocess.run([sys.executable, "-m", "handled"], cwd=tmp_path, env=env, timeout=60)
    assert done.returncode == (130 if forget else -signal.SIGINT)


def test_the_cli_forgets_a_handled_interrupt(tmp_path):
    """The CLI's main clears the mark whatever it returns: here a KeyboardInterrupt raised in exec
    while the parser imports (as rosbags' and dataclasses' do), which main reports and returns 130."""
    (tmp_path / "interrupted_cli.py").write_text(
        "import sys\n"
        "from uav_tracking import cli\n"
        "import uav_tracking.sim.processes\n"          # imported already: nothing execs after the interrupt
        "def build_parser():\n"
        "    exec('raise KeyboardInterrupt')\n"
        "cli.build_parser = build_parser\n"
        "sys.exit(cli.main(['simulate']))\n")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    done = subprocess.run([sys.executable, "-m", "interrupted_cli"], cwd=tmp_path, env=env, timeout=60,
                          capture_output=True, text=True)
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip() == "uav-tracking: interrupted"
