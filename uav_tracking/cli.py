"""The ``uav-tracking`` command line.

Exit status: 0 on success, 2 on a bad scenario file or bad arguments (one line naming the file
and the key, no traceback), 1 on an unexpected error.

Over 400 lines because it holds every subcommand's parser and handler, the one place a user's
command line is checked; the work itself is in the modules each handler calls.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from .errors import ConfigError


def _plain_number(text: str, kind):
    """``kind(text)`` for a number written in ASCII without underscores (Python's int and float
    also read other scripts' digits, ``--seed ١٢`` would be 12, and ``1_0`` as 10, which a
    scenario file and a node read as text); ArgumentTypeError otherwise."""
    try:
        if not text.isascii() or "_" in text:
            raise ValueError
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def integer(text: str) -> int:
    """An argparse type: an integer in ASCII digits (``--seed``)."""
    return _plain_number(text, int)


def number(text: str) -> float:
    """An argparse type: a number in ASCII digits (``--duration``; its range is the scenario's)."""
    return _plain_number(text, float)


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a count of workers)."""
    value = _plain_number(text, int)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def run_count(text: str) -> int:
    """An argparse type: a number of runs, 1 to :data:`~uav_tracking.sim.sweep.MAX_RUNS`."""
    from .sim.sweep import MAX_RUNS

    value = positive_int(text)
    if value > MAX_RUNS:
        raise argparse.ArgumentTypeError(f"at most {MAX_RUNS} runs, got {value}")
    return value


def usable_workers(workers: int, runs: int | None = None) -> int:
    """``workers`` capped at the CPU count and the run count; says so on stderr when it caps."""
    cpus = os.cpu_count() or 1
    limit = cpus if runs is None else min(cpus, runs)
    if workers > limit:
        runs_text = "" if runs is None else f" and {runs} run{'s' if runs != 1 else ''}"
        print(f"uav-tracking: --workers {workers}: using {limit} ({cpus} CPUs{runs_text})", file=sys.stderr)
        return limit
    return workers


def _writable_parent(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path``, or None if an ancestor is not a directory."""
    for parent in path.absolute().parents:
        if parent.exists():
            return parent if parent.is_dir() else None
    return None


def check_output(path, option: str, kind: str = "file", must_not_exist: bool = False) -> None:
    """Refuse an output path before any work starts (ConfigError naming the option and the path).

    ``kind`` is ``file`` (it must not be a directory) or ``dir`` (it must not be a file); its
    nearest existing ancestor must be a writable directory.
    """
    if path is None or (option == "--json" and str(path) == STDOUT):
        return
    if str(path) == "":
        raise ConfigError(f"{option}: an empty path")
    if kind == "file" and str(path).endswith("/"):
        raise ConfigError(f"{option} {path}: ends with '/', a folder (expected a file name)")
    path = Path(path)
    where = f"{option} {path}"
    try:
        _check_output_path(path, where, kind, must_not_exist)
    except OSError as error:                      # e.g. a name longer than the file system allows
        raise ConfigError(f"{where}: {error.strerror or error}") from None


def _check_output_path(path: Path, where: str, kind: str, must_not_exist: bool) -> None:
    if must_not_exist and path.exists():
        raise ConfigError(f"{where}: exists already (outputs are never overwritten; choose another)")
    if kind == "file" and path.is_dir():
        raise ConfigError(f"{where}: is a directory (expected a file name)")
    if kind == "dir" and path.exists() and not path.is_dir():
        raise ConfigError(f"{where}: is a file (expected a folder)")
    if path.is_file():
        if not os.access(path, os.W_OK):
            raise ConfigError(f"{where}: is not writable")
        return
    parent = path if path.is_dir() else _writable_parent(path)
    if parent is None:
        raise ConfigError(f"{where}: a parent of it is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{where}: {parent} is not writable")


# command -> [(argument attribute, option name, kind)] of the outputs checked before any work
OUTPUTS = {
    "simulate": [("json", "--json", "file"), ("trace", "--trace", "file"), ("plots", "--plots", "dir")],
    "system": [("json", "--json", "file"), ("trace", "--trace", "file"), ("plots", "--plots", "dir")],
    "analyze": [("json", "--json", "file"), ("trace", "--trace", "file"), ("plots", "--plots", "dir")],
    "bench": [("json", "--json", "file")],
    "montecarlo": [("json", "--json", "file")],
    "experiment": [("out", "--out", "dir")],
    "report": [("out", "--out", "dir")],
    "sweep": [("out", "--out", "dir")],
}


# command -> [(argument attribute, option name)] of the files and bag folders it reads
INPUTS = {
    "simulate": [("config", "--config"), ("faults", "--faults")],
    "system": [("config", "--config"), ("faults", "--faults")],
    "analyze": [("bag", "the bag")],
    "montecarlo": [("config", "--config"), ("faults", "--faults")],
    "sweep": [("config", "--config"), ("faults", "--faults")],
    "experiment": [("plt", "--plt")],
    "report": [("plt", "--plt")],
}


def check_outputs(args) -> None:
    """Every output path of the command, checked before it starts (item: fail before the work):
    writable, and neither one of the command's inputs, inside an input bag folder, inside the bag
    ``system`` records, nor another output of the same command (it would overwrite it)."""
    outputs = [(getattr(args, attribute, None), option, kind) for attribute, option, kind in OUTPUTS.get(args.command, [])]
    for path, option, kind in outputs:
        check_output(path, option, kind)
    inputs = [(getattr(args, attribute, None), option) for attribute, option in INPUTS.get(args.command, [])]
    for path, option in inputs:
        if path is not None and str(path) == "":
            raise ConfigError(f"{option}: an empty path")
    # (path, what it is, named with its path)
    taken = [(path, f"the input bag {path}" if option == "the bag" else f"the input {option} {path}")
             for path, option in inputs if path is not None]
    if args.command == "system" and getattr(args, "bag", None) is not None:
        check_output(args.bag, "--bag", "dir", must_not_exist=True)
        taken.append((args.bag, f"the bag being recorded, --bag {args.bag}"))
    for path, option, _ in outputs:
        if path is None or (option == "--json" and str(path) == STDOUT):
            continue
        where = Path(path).absolute()
        for other, what in taken:
            if where == Path(other).absolute():
                raise ConfigError(f"{option} {path}: is {what}: writing it would overwrite it")
            if Path(other).absolute() in where.parents:
                raise ConfigError(f"{option} {path}: lies inside {what}: writing it would overwrite what it holds")
        taken.append((path, f"the output {option} {path}"))


def _progress_bar(total: int, description: str, unit: str = "step"):
    """A tqdm bar on stderr that shows itself only for runs longer than two seconds."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=description, unit=unit, file=sys.stderr, delay=2.0,
               leave=False, mininterval=0.5)
    last = [0]
    every = max(1, total // 500)         # a call per step costs more than the bar can show

    def update(done: int, _total: int) -> None:
        if done - last[0] < every and done < total:
            return
        bar.update(done - last[0])
        last[0] = done
        if done >= total:
            bar.close()

    return update


def _json_ready(value):
    """Replace non-finite floats by None so the JSON is strict."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def writing(option: str, path, write) -> None:
    """Run ``write()``, the writing of an output; an error of the system (a full disk: /dev/full
    fails at the flush, where Python names no file) becomes a ConfigError naming the option and the
    path."""
    try:
        write()
    except OSError as error:
        raise ConfigError(f"{option} {path}: cannot write: {error.strerror or error}") from None


STDOUT = "-"        # --json -: the JSON on stdout (and the command's table on stderr); --json only


def write_json_output(path, value, option: str = "--json") -> None:
    """``value`` as strict JSON at ``path`` (its folder made; ``-``: stdout), named on failure."""
    text = json.dumps(_json_ready(value), indent=2) + "\n"

    def write():
        if str(path) == STDOUT:
            sys.stdout.write(text)
            sys.stdout.flush()
            return
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text)

    writing(option, path, write)


def table_stream(json_path):
    """Where a command prints its table: stderr when its JSON goes to stdout, else stdout."""
    return sys.stderr if json_path is not None and str(json_path) == STDOUT else sys.stdout


def write_outputs(record, scenario, metrics, json_path=None, trace_path=None, plots_dir=None) -> None:
    if json_path:
        write_json_output(json_path, metrics)
    if trace_path:
        def trace():
            Path(trace_path).parent.mkdir(parents=True, exist_ok=True)
            record.write_trace(trace_path)

        writing("--trace", trace_path, trace)
    if plots_dir:
        from .sim.plots import plot_mission

        writing("--plots", plots_dir, lambda: plot_mission(record, scenario, plots_dir))


def format_metrics(metrics: dict) -> str:
    """A short table of a mission's metrics for the terminal ("n/a": no data, e.g. a topic missing
    from a bag; "never": the UAV did not arrive)."""
    def number(value, digits=1, none="n/a"):
        return none if value is None else f"{value:.{digits}f}"

    lines = [f"method {metrics['method']}  seed {metrics['seed']}  UAVs {metrics['n_uavs']}  "
             f"duration {metrics['duration_s']:.0f} s",
             f"{'UAV':>4} {'arrival (s)':>12} {'dist. err (m)':>14} {'speed cons.':>12} {'turn cons. (rad)':>17}"]
    for uav in metrics["uavs"]:
        no_state = any(t.endswith("/state") for t in uav.get("missing_topics", ()))
        never = "n/a" if no_state else "never"
        lines.append(f"{uav['id']:>4} {number(uav['arrival_time_s'], none=never):>12} "
                     f"{number(uav['mean_distance_error_m'], 2, none=never):>14} "
                     f"{number(uav['speed_consumption']):>12} {number(uav['turn_consumption']):>17}")
    phase = metrics["mean_phase_error_deg"]
    team_never = "n/a" if any(t.endswith("/state") for t in metrics.get("missing_topics", ())) else "never"
    lines.append(f"phase error {'n/a' if phase is None else f'{phase:.2f} deg'}   geometry residual "
                 f"{number(metrics['geometry_residual'], 3, none=team_never)}   CRLB mean "
                 f"{number(metrics['crlb_mean_m2'])} m^2   RMSE mean {number(metrics['rmse_mean_m'], 2)} m")
    solve = metrics["solve_time_ms"]
    times = ("n/a" if solve["mean"] is None else
             f"{solve['mean']:.3f} ms mean, {solve['p99']:.3f} ms p99, {solve['max']:.3f} ms max")
    lines.append(f"planner: {times}, {number(metrics['iterations']['mean'], 2)} iterations mean; "
                 f"rejected measurements {number(metrics['rejected_measurements'], 0)}")
    return "\n".join(lines)


def report_mission(record, scenario, args) -> int:
    """Metrics, the requested files, and the table on stdout (simulate, system, analyze)."""
    from .sim.metrics import compute_metrics

    metrics = compute_metrics(record, scenario)
    write_outputs(record, scenario, metrics, args.json, args.trace, args.plots)
    print(format_metrics(metrics), file=table_stream(args.json))
    return 0


def warn_about(scenario) -> None:
    """Warnings on stderr, before a mission runs: the scenario's (``Scenario.warnings``: keys set
    where they have no effect, a radar too weak to hold a track alone), and gaps of the recorded target's flown stretch that the
    interpolation bridges as a straight drive (longer ones are refused: sim/trajectory.py)."""
    for said in scenario.warnings:
        print(f"uav-tracking: warning: {scenario.source}: {said}", file=sys.stderr)
    if scenario.target_trajectory is None:
        return
    from .sim.trajectory import bridged_gaps_warning, read_plt

    path, first_fix, last_fix = scenario.target_trajectory
    warning = bridged_gaps_warning(path, read_plt(path, first_fix, last_fix), scenario.duration)
    if warning:
        print(f"uav-tracking: warning: {warning}", file=sys.stderr)


def cmd_simulate(args) -> int:
    from .sim.engine import simulate
    from .sim.scenario import load_scenario

    scenario = load_scenario(args.config, args.faults, args.set).with_overrides(args.method, args.seed, args.duration)
    warn_about(scenario)
    record = simulate(scenario, progress=_progress_bar(scenario.n_steps, f"simulate {scenario.name}"))
    return report_mission(record, scenario, args)


def warn_about_recording(bag, scenario, record) -> None:
    """What a mission's recording lacks, on stderr (``analyze`` and ``system`` alike): an early end, a
    late start or a hole, messages left out of the analysis, topics with no messages at all."""
    from .ros.bag import missing_topics

    if record.planned_duration is not None and scenario.duration < record.planned_duration - 1e-9:
        ended = float(record.times[-1]) + scenario.time_step
        if ended < record.planned_duration - 1e-9:
            print(f"uav-tracking: warning: {bag}: the recording holds {scenario.duration:g} s of the mission's "
                  f"{record.planned_duration:g} s (it stopped early, at {ended:g} s): the metrics cover what it "
                  "holds", file=sys.stderr)
        else:               # steps missing at its start (nodes started late) or inside it
            missing = int(round((record.planned_duration - scenario.duration) / scenario.time_step))
            first = float(record.times[0])
            where = (f"it begins at {first:g} s: its UAVs started after the mission's t = 0" if first > 0.0 else
                     "inside it: steps without the target's truth (a target_sim that stalled), a recorder that "
                     "missed messages, or chunks bag-repair dropped")
            print(f"uav-tracking: warning: {bag}: {missing} of the mission's "
                  f"{int(round(record.planned_duration / scenario.time_step))} steps are missing from the "
                  f"recording ({where}): the metrics cover what it holds", file=sys.stderr)
    for topic, (count, first) in sorted(record.skipped_messages.items()):
        print(f"uav-tracking: warning: {bag}: {count} message{'s' if count > 1 else ''} on {topic} left out "
              f"of the analysis (the first: {first})", file=sys.stderr)
    absent = missing_topics(record)
    if absent:
        print(f"uav-tracking: warning: {bag}: no messages on {', '.join(absent)}: what depends on "
              f"them is reported as n/a (null in the JSON)", file=sys.stderr)


def cmd_system(args) -> int:
    import signal

    if args.rate is not None and args.mode != "realtime":
        print("uav-tracking system: error: argument --rate: only with --mode realtime (a lockstep mission "
              "steps as fast as its nodes do)", file=sys.stderr)
        return 2
    chosen = {}

    def announce(domain_id, bag):
        chosen["bag"] = bag
        print(f"uav-tracking: ROS domain {domain_id}; bag {bag}", file=sys.stderr, flush=True)

    try:
        # Imported here: a stop while they import (a second of rosbags and rclpy) says what it left.
        from .ros.bag import read_mission
        from .ros.system import run_system
        from .sim.scenario import load_scenario

        warn_about(load_scenario(args.config, args.faults, args.set).with_overrides(
            args.method, args.seed, args.duration))
        bag = run_system(args.config, args.method, args.seed, args.duration, args.bag, faults=args.faults,
                         domain_id=args.domain_id, announce=announce, settings=args.set,
                         compression=args.compression, mode=args.mode, rate=1.0 if args.rate is None else args.rate,
                         processes=args.processes,
                         namespace=args.namespace)
    except RuntimeError as error:
        print(f"uav-tracking: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as stop:       # Ctrl-C, or Terminated by SIGTERM or SIGHUP
        from .sim.processes import Terminated

        said = f"stopped by {signal.Signals(stop.signum).name}" if isinstance(stop, Terminated) else "interrupted"
        print(f"uav-tracking: {said}{_what_was_recorded(chosen.get('bag', args.bag))}", file=sys.stderr)
        return stop.exit_status if isinstance(stop, Terminated) else 130
    scenario, record = read_mission(bag)
    warn_about_recording(bag, scenario, record)
    code = report_mission(record, scenario, args)
    print(f"bag: {bag}", file=table_stream(args.json))
    return code


def _what_was_recorded(bag) -> str:
    """Where a stopped `system` left its recording, as the end of its last line (a stop in the first
    second, before the recorder started, said "the bag so far" of a folder that did not exist)."""
    if bag is None:
        return "; stopped before the mission started: nothing was written"
    bag = Path(bag)
    if (bag / "metadata.yaml").exists():
        return f"; the bag so far: {bag}"
    if bag.exists():
        return f"; the bag {bag} was not closed: uav-tracking bag-repair {bag}"
    if Path(f"{bag}.logs").exists():
        return f"; stopped before the recording began: no bag, the nodes' logs in {bag}.logs"
    return "; stopped before the mission started: nothing was written"


def cmd_analyze(args) -> int:
    from .ros.bag import read_mission

    scenario, record = read_mission(args.bag)
    warn_about_recording(args.bag, scenario, record)
    return report_mission(record, scenario, args)


def cmd_bag_repair(args) -> int:
    from .ros.bag import repair_bag

    result = repair_bag(args.bag)
    if result.damaged is None:
        print(f"{result.path}: nothing to repair (metadata.yaml and all {result.recovered} messages are readable)")
        return 0
    losses = [f"{result.dropped} unreadable messages dropped" if result.dropped else "",
              f"{result.bad_chunks} damaged chunks dropped (CRC mismatch or not decompressing)"
              if result.bad_chunks else "",
              f"{result.damaged_records} damaged records skipped" if result.damaged_records else ""]
    print(f"repaired {result.path}: {', '.join([f'{result.recovered} messages recovered', *filter(None, losses)])}; "
          f"the damaged folder is {result.damaged}")
    if result.scenario_lost:
        print(f"uav-tracking: warning: {result.path}: no /mission/scenario message survived the repair (it was "
              "in a damaged chunk): analyze cannot read this bag; replay can", file=sys.stderr)
    return 0


def cmd_replay(args) -> int:
    from .ros import topics
    from .ros.bag import bag_topics
    from .ros.errors import BagError
    from .ros.replay import bag_messages

    wanted = None
    if args.topics:
        held = bag_topics(args.bag)
        unknown = sorted(set(args.topics) - set(held))
        if unknown:
            raise BagError(f"{args.bag}: no topic {', '.join(unknown)} in this bag; its topics: "
                           f"{', '.join(sorted(held))}")
        wanted = set(args.topics) - {topics.CLOCK}
    messages = [m for m in bag_messages(args.bag, wanted, check=True) if m[1] != topics.CLOCK]
    if not messages:
        raise BagError(f"{args.bag}: no messages to replay on the selected topics (besides /clock, "
                       f"which replay publishes itself)")

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from .ros.host import _rcl_error_line, _stderr_held
    from .ros.params import reject_unknown_overrides
    from .ros.replay import ReplayNode

    # Everything after --ros-args goes to rcl, as for a node: remappings (-r /clock:=/x), parameters
    # of the replay node (-p use_sim_time:=true), --log-level, ...
    argv = ["uav-tracking replay", *(["--ros-args", *args.ros_args] if args.ros_args is not None else [])]
    try:
        with _stderr_held() as release:
            rclpy.init(args=argv)
            release()
    except RuntimeError as error:          # rclpy's RCLError: arguments rcl does not accept
        print(f"uav-tracking: error: replay --ros-args: {_rcl_error_line(error)}", file=sys.stderr)
        return 2
    node = None
    try:
        node = ReplayNode(args.bag, args.rate, args.topics, args.wait, messages=messages)
        reject_unknown_overrides(node, argv)      # a -p the replay node does not have: exit 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        bar = _progress_bar(len(node.messages), f"replay {Path(args.bag).name}")
        while rclpy.ok() and not node.finished:
            executor.spin_once(timeout_sec=0.05)
            bar(node.index, len(node.messages))
        print(f"replayed {node.index} messages from {args.bag}")
    except ValueError as error:
        print(f"uav-tracking: error: {error}", file=sys.stderr)
        return 2
    except rclpy.exceptions.InvalidParameterTypeException as error:      # e.g. -p use_sim_time:=maybe
        print(f"uav-tracking: error: replay --ros-args: {error}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _clock_rate(text: str) -> float:
    """system --rate: 0 (wall time), or a clock from the slowest to the fastest the orchestrator
    runs, refused before any node starts."""
    rate = _non_negative_finite(text)
    return rate if rate == 0.0 else _replay_rate(text)


def _replay_rate(text: str) -> float:
    """A /clock rate: from ``MIN_CLOCK_RATE`` (a 1000 s mission in a day) to ``MAX_CLOCK_RATE``
    times real time."""
    from .ros.topics import MAX_CLOCK_RATE, MIN_CLOCK_RATE

    rate = _positive_finite(text)
    if not MIN_CLOCK_RATE <= rate <= MAX_CLOCK_RATE:
        raise argparse.ArgumentTypeError(f"{text!r}: from {MIN_CLOCK_RATE:g} to {MAX_CLOCK_RATE:g} times real time")
    return rate


def _wait_time(text: str) -> float:
    """replay --wait: 0 to an hour of wall time."""
    wait = _non_negative_finite(text)
    if wait > 3600.0:
        raise argparse.ArgumentTypeError(f"{text!r}: at most 3600 s")
    return wait


def _namespace(text: str) -> str:
    """A ROS namespace such as /team_a (absolute, tokens of letters, digits and '_')."""
    import re

    if text in ("", "/"):
        return ""
    if not re.fullmatch(r"(/[A-Za-z_][A-Za-z0-9_]*)+", text):
        raise argparse.ArgumentTypeError(f"{text!r} is not an absolute ROS namespace such as /team_a")
    if "__" in text:      # rcl's remap lexer reads __ as a token: -r __ns:=/a__b failed in every node
        raise argparse.ArgumentTypeError(f"{text!r}: a ROS namespace cannot hold a double underscore '__'")
    if len(text) > MAX_NAMESPACE_LENGTH:
        raise argparse.ArgumentTypeError(f"{text!r}: longer than {MAX_NAMESPACE_LENGTH} characters (the topics "
                                         "under it must fit ROS's 255-character names)")
    return text


MAX_NAMESPACE_LENGTH = 200


def _positive_finite(text: str) -> float:
    """argparse type: a finite number > 0 (``--rate``)."""
    value = number(text)
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return value


def _non_negative_finite(text: str) -> float:
    """argparse type: a finite number >= 0 (``--wait``)."""
    value = number(text)
    if not math.isfinite(value) or value < 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
    return value


def cmd_bench(args) -> int:
    from .benchmark import format_results, run_benchmarks

    config_dir = Path(__file__).resolve().parent.parent / "config"
    if not config_dir.exists():
        from ament_index_python.packages import get_package_share_directory

        config_dir = Path(get_package_share_directory("uav_tracking")) / "config"
    say = lambda m: print(m, file=sys.stderr)  # noqa: E731
    if args.ros or args.team_sizes or args.instructions:   # where the time goes beyond the planner kernel
        import shutil

        from . import bench_system
        from .benchmark import _team_config

        if args.instructions and shutil.which("valgrind") is None:
            print("uav-tracking: error: --instructions: valgrind is not on PATH (Debian: apt install valgrind)",
                  file=sys.stderr)
            return 2
        results = {"startup": bench_system.startup()}
        config_for = lambda n: _team_config(config_dir, n)  # noqa: E731
        if args.ros:
            duration = 30.0 if args.quick else 120.0
            results["ros_graph"] = bench_system.ros_graph(config_for, (2, 5), duration, say, processes="one")
            results["ros_graph_per_node"] = bench_system.ros_graph(config_for, (2, 5), duration, say,
                                                                   processes="per-node")
        if args.team_sizes:
            results["team_sizes"] = bench_system.team_sizes(config_for, args.team_sizes,
                                                            100.0 if args.quick else 200.0, say)
            results["paper_mission"] = bench_system.paper_mission(config_for(2), 1 if args.quick else 3)
        if args.instructions:
            results["instructions"] = bench_system.instructions(
                config_for, (2, 5), (5.0, 25.0) if args.quick else (20.0, 120.0), say)
        if args.json:
            write_json_output(args.json, results)
        print(bench_system.format_system(results), file=table_stream(args.json))
        return 0
    results = run_benchmarks(config_dir, quick=args.quick, progress=say)
    if args.json:
        write_json_output(args.json, results)
    print(format_results(results), file=table_stream(args.json))
    return 0


def _team_sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected team sizes such as 2,5,10") from None
    if not sizes or any(not 1 <= n <= 100 for n in sizes):
        raise argparse.ArgumentTypeError(f"{text!r}: every team size must be in 1..100")
    return sizes


def cmd_experiment(args) -> int:
    from .experiments import run_experiment

    out = Path(args.out or f"out/experiments/{args.name}")
    if args.runs is not None and args.name != "table2":
        print(f"uav-tracking: --runs: {args.name} has a fixed design; only table2 takes --runs", file=sys.stderr)
    runs = args.runs or (4 if args.quick else 100)
    workers = usable_workers(args.workers, runs if args.name == "table2" else None)
    if args.name != "geolife" and (args.first_fix is not None or args.last_fix is not None):
        raise ConfigError(f"--first-fix/--last-fix: only for experiment geolife, not {args.name}")
    from .sim.cluster import missions_on

    import time

    started = time.time()
    with missions_on(args.scheduler, workers):
        run_experiment(args.name, out, args.runs, workers, args.quick, args.plt, args.ros,
                       first_fix=args.first_fix, last_fix=args.last_fix)
    # The figures this run wrote (wind and timing write none: "figures in" named an empty claim).
    figures = [path for path in (*out.glob("*.png"), *out.glob("*/*.png"))
               if path.is_file() and path.stat().st_mtime >= started - 1.0]   # is_file: no dangling link
    said = f"{len(figures)} figure{'s' * (len(figures) != 1)} in {out}/" if figures else "no figures"
    print(f"{args.name}: results in {out}/{args.name.replace('-', '_')}.json, {said}")
    return 0


def cmd_montecarlo(args) -> int:
    from .experiments import _bar, montecarlo
    from .sim.cluster import missions_on
    from .sim.scenario import load_scenario

    scenario = load_scenario(args.config, args.faults, args.set).with_overrides(args.method)
    warn_about(scenario)
    workers = usable_workers(args.workers, args.runs)
    with missions_on(args.scheduler, workers):
        summary, _ = montecarlo(scenario, args.runs, workers, _bar(args.runs, f"montecarlo {scenario.name}"))
    if args.json:
        write_json_output(args.json, summary)
    print(format_summary(summary, scenario.name), file=table_stream(args.json))
    return 0


def format_summary(summary: dict, name: str) -> str:
    """A Monte Carlo summary as a short table: mean +- std over the runs of each UAV's metrics,
    then the team's (the whole summary is what ``--json`` writes)."""
    def cell(entry, digits=2):
        if not isinstance(entry, dict):
            return "n/a" if entry is None else (f"{entry:.{digits}f}" if isinstance(entry, float) else str(entry))
        if entry.get("mean") is None:
            return "n/a"
        return f"{entry['mean']:.{digits}f} +- {entry['std']:.{digits}f}"

    per_uav = list(summary["uavs"][0]) if summary.get("uavs") else []
    lines = [f"{name}: {summary['runs']} runs (mean +- std over the runs)",
             "   UAV " + "".join(f"{key:>28}" for key in per_uav)]
    for number, uav in enumerate(summary.get("uavs", []), 1):
        lines.append(f"{number:>6} " + "".join(f"{cell(uav[key]):>28}" for key in per_uav))
    team = [(key, value) for key, value in summary.items() if key not in ("runs", "uavs")]
    width = max((len(key) for key, _ in team), default=0)
    lines += [f"{key:<{width}}  {cell(value, 3)}" for key, value in team]
    return "\n".join(lines)


def cmd_report(args) -> int:
    from .experiments import write_report

    from .sim.cluster import missions_on

    workers = usable_workers(args.workers)
    with missions_on(args.scheduler, workers):
        path = write_report(args.out, quick=args.quick, workers=workers, plt_path=args.plt,
                            first_fix=args.first_fix, last_fix=args.last_fix)
    print(f"report: {path}")
    return 0


def cmd_sweep(args) -> int:
    from .sim.cluster import missions_on
    from .sim.sweep import Grid, run_sweep

    grid = Grid(args.config, args.set)             # every value validated before any run
    for scenario in {(s.target_trajectory, s.duration, s.warnings): s for s in grid.scenarios}.values():
        warn_about(scenario)          # once per track, mission length and ignored keys
    total = len(grid.points) * args.runs
    workers = usable_workers(args.workers, total)
    with missions_on(args.scheduler, workers):
        result = run_sweep(args.config, args.set, args.runs, args.out, workers,
                           _progress_bar(total, f"sweep {len(grid.points)} points", unit="run"), grid=grid)
    print(f"sweep: {result['points']} points x {args.runs} runs, {result['rows']} rows in {result['csv']}, "
          f"{len(result['figures'])} figures in {Path(args.out) / 'figures'}/")
    return 0


def _add_scheduler(parser) -> None:
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the missions on a Dask cluster: 'local' (a LocalCluster of --workers "
                             "processes) or a scheduler address, e.g. tcp://host:8786 (default: a process pool)")


def _add_outputs(parser, faults=False) -> None:
    parser.add_argument("--json", help="write the metrics here")
    parser.add_argument("--trace", help="write the per-step trace CSV here")
    parser.add_argument("--plots", help="write PNG figures into this folder")
    if faults:
        parser.add_argument("--faults", help="a YAML file with a 'faults:' mapping merged into the scenario")
        _add_set(parser)


def _add_set(parser) -> None:
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key (dotted, e.g. safety.enabled=false; repeatable)")


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (no usage block), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _add_fix_range(parser) -> None:
    """--first-fix/--last-fix of the GeoLife experiment (default: see experiments.geolife_fixes)."""
    parser.add_argument("--first-fix", type=integer, help="geolife: first fix of the .plt to fly (0-based; default: "
                        "the config's for the default file, else the longest stretch without a gap > 10 s)")
    parser.add_argument("--last-fix", type=integer, help="geolife: last fix (inclusive; -1 = the file's last)")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="uav-tracking", description="Cooperative standoff tracking of a ground target by "
                           "fixed-wing UAVs (observation-driven MPC): missions in-process or through the ROS 2 "
                           "graph, bags, experiments. Each command's options: uav-tracking COMMAND --help.")
    commands = parser.add_subparsers(dest="command", required=True)

    sim = commands.add_parser("simulate", help="run a mission in-process (no ROS)")
    sim.add_argument("--config", required=True, help="scenario file (config/*.yaml)")
    sim.add_argument("--method", choices=("mpc", "lvfg"), help="override the scenario's method")
    sim.add_argument("--seed", type=integer, help="override the scenario's seed")
    sim.add_argument("--duration", type=number, help="override the mission length (s)")
    _add_outputs(sim, faults=True)
    sim.set_defaults(handler=cmd_simulate)

    system = commands.add_parser("system", help="run a mission through the ROS graph")
    system.add_argument("--config", required=True, help="scenario file (config/*.yaml)")
    system.add_argument("--method", choices=("mpc", "lvfg"))
    system.add_argument("--seed", type=integer)
    system.add_argument("--duration", type=number)
    system.add_argument("--bag", help="bag folder to create (default bags/<scenario>_<method>_seed<N>_<time>)")
    system.add_argument("--domain-id", type=integer,
                        help="ROS_DOMAIN_ID 0..232 (default: one of 100..230 no other `system` here holds)")
    from .ros.bag_options import COMPRESSIONS, DEFAULT_COMPRESSION
    from .ros.system import PROCESS_LAYOUTS

    system.add_argument("--compression", choices=COMPRESSIONS, default=DEFAULT_COMPRESSION,
                        help=f"MCAP chunk compression of the bag (default {DEFAULT_COMPRESSION})")
    system.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep (a barrier per step, equal to `simulate`) or realtime (every node on "
                             "its own timers on a free-running /clock)")
    system.add_argument("--processes", choices=PROCESS_LAYOUTS,
                        help="one: every node in one process, sharing one DDS participant (about half "
                             "the CPU; lockstep's default); per-node: a process per node, as deployed (real "
                             "time's default: no node's work delays another's timers)")
    system.add_argument("--rate", type=_clock_rate,
                        help="with --mode realtime: the /clock's speed, times real time (default 1; 0: wall time)")
    system.add_argument("--namespace", type=_namespace, default="",
                        help="run the team under this namespace, e.g. /team_a (its /clock remapped to NS/clock)")
    _add_outputs(system, faults=True)
    system.set_defaults(handler=cmd_system)

    analyze = commands.add_parser("analyze", help="metrics, trace and figures from a recorded bag")
    analyze.add_argument("bag", help="bag folder")
    _add_outputs(analyze)
    analyze.set_defaults(handler=cmd_analyze)

    repair = commands.add_parser("bag-repair", help="rebuild a bag whose recorder was killed")
    repair.add_argument("bag", help="bag folder (an MCAP file without metadata.yaml, or damaged); "
                                    "a healthy bag is left untouched")
    repair.set_defaults(handler=cmd_bag_repair)

    replay = commands.add_parser("replay", help="play a bag's messages on a /clock taken from the bag")
    replay.add_argument("bag", help="bag folder")
    replay.add_argument("--rate", type=_replay_rate, default=1.0,
                        help="speed relative to real time, from 0.01 to 1000 (default 1)")
    replay.add_argument("--topics", nargs="+", help="only these topics (default: all but /clock)")
    replay.add_argument("--wait", type=_wait_time, default=10.0,
                        help="seconds to wait for a subscriber on every topic before playing (default 10)")
    replay.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, metavar="ARG",
                        help="everything after it goes to the replay node's rclpy init, as for a node "
                             "(e.g. -r /clock:=/sim_clock, -p use_sim_time:=true); last on the line")
    replay.set_defaults(handler=cmd_replay)

    bench = commands.add_parser("bench", help="time the planner beside a reference, scipy and CasADi")
    bench.add_argument("--json", help="write the results here")
    bench.add_argument("--quick", action="store_true", help="short missions, few instances (a smoke run)")
    bench.add_argument("--ros", action="store_true",
                       help="the ROS graph instead: lockstep system wall time and CPU per UAV-step, 2 and 5 UAVs, "
                            "its nodes in one process and in a process each")
    bench.add_argument("--team-sizes", type=_team_sizes, metavar="N,N,...",
                       help="simulate by team size: mission wall time and time per UAV-step (e.g. 2,5,10,20,50)")
    bench.add_argument("--instructions", action="store_true",
                       help="simulate's instructions per UAV-step under valgrind's callgrind, 2 and 5 UAVs: "
                            "a count that repeats whatever the machine's load (slow: about 4 min)")
    bench.set_defaults(handler=cmd_bench)

    from .experiment_names import EXPERIMENT_NAMES

    experiment = commands.add_parser("experiment", help="one of the paper's experiments, or one of ours "
                                                        "(docs/paper-reproduction.md)")
    experiment.add_argument("name", choices=sorted(EXPERIMENT_NAMES))
    experiment.add_argument("--runs", type=run_count, help="Monte Carlo runs (table2; default 100, 4 with --quick)")
    experiment.add_argument("--workers", type=positive_int, default=2,
                            help="worker processes (at most the CPU count; for table2 also the run count)")
    experiment.add_argument("--quick", action="store_true", help="few runs, short missions")
    experiment.add_argument("--out", help="output folder (default out/experiments/NAME)")
    experiment.add_argument("--plt", help="GeoLife .plt file (geolife; default ../shared/data/geolife/...)")
    _add_fix_range(experiment)
    experiment.add_argument("--ros", action="store_true", help="faults: also run each fault case through the ROS graph")
    _add_scheduler(experiment)
    experiment.set_defaults(handler=cmd_experiment)

    montecarlo = commands.add_parser("montecarlo", help="Monte Carlo runs of a scenario over seeds 1..N")
    montecarlo.add_argument("--config", required=True, help="scenario file (config/*.yaml)")
    montecarlo.add_argument("--method", choices=("mpc", "lvfg"), help="override the scenario's method")
    montecarlo.add_argument("--runs", type=run_count, default=100, help="runs (seeds 1..N)")
    montecarlo.add_argument("--workers", type=positive_int, default=2,
                            help="worker processes (at most the CPU count and the run count)")
    montecarlo.add_argument("--json", help="write the summary (metrics over the runs) here")
    montecarlo.add_argument("--faults", help="a YAML file with a 'faults:' mapping merged into the scenario")
    _add_set(montecarlo)
    _add_scheduler(montecarlo)
    montecarlo.set_defaults(handler=cmd_montecarlo)

    report = commands.add_parser("report", help="run every experiment and write OUT/REPORT.md")
    report.add_argument("--out", required=True, help="output folder: REPORT.md, every experiment's JSON and figures")
    report.add_argument("--quick", action="store_true", help="few runs, short missions (under 10 minutes)")
    report.add_argument("--workers", type=positive_int, default=2,
                        help="worker processes (at most the CPU count)")
    report.add_argument("--plt", help="GeoLife .plt file")
    _add_fix_range(report)
    _add_scheduler(report)
    report.set_defaults(handler=cmd_report)

    sweep = commands.add_parser("sweep", help="Monte Carlo runs over a grid of --set values, one tidy CSV")
    sweep.add_argument("--config", required=True, help="scenario file (config/*.yaml)")
    sweep.add_argument("--set", action="append", required=True, metavar="KEY=V1,V2,...",
                       help="a scenario key (dotted) and its values; repeatable: the grid is the product")
    sweep.add_argument("--runs", type=run_count, required=True, help="runs per grid point (seeds 1..N)")
    sweep.add_argument("--out", required=True, help="output folder: sweep.csv and figures/")
    sweep.add_argument("--workers", type=positive_int, default=2,
                       help="worker processes (at most the CPU count and the run count)")
    _add_scheduler(sweep)
    sweep.set_defaults(handler=cmd_sweep)
    return parser


def main(argv=None) -> int:
    try:
        return _main(argv)
    finally:                                # a handled Ctrl-C ends with the status chosen, not by SIGINT
        from .sim.processes import forget_interrupt

        forget_interrupt()


def _main(argv) -> int:
    try:                                    # a Ctrl-C while the parser's modules import: no traceback
        from .ros.errors import BagError

        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        print("uav-tracking: interrupted", file=sys.stderr)
        return 130
    try:
        check_outputs(args)
        return args.handler(args)
    except (ConfigError, BagError) as error:
        print(f"uav-tracking: error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:                 # the reader went away (e.g. `| head`): nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as error:                # an output the system refused: disk full, /proc, ...
        where = f"{error.filename}: " if error.filename else ""
        print(f"uav-tracking: error: {where}{error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:
        from .sim.processes import Terminated

        if isinstance(stop, Terminated):
            print(f"uav-tracking: stopped by {stop}", file=sys.stderr)
            return stop.exit_status
        print("uav-tracking: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
