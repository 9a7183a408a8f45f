"""Sensing as it is through ROS: the scan message (zero, one or several detections, their labels),
the tentative flag of an estimate, and lockstep missions with a non-ideal radar (misses, clutter,
outliers, latency, a radar out of phase with the planning step) recorded through ROS and read
back with read_mission equal to the in-process simulator's record, bit for bit. Own ROS domain."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from uav_tracking.core.estimation import TargetEstimate
from uav_tracking.core.wire import transmitted_heading
from uav_tracking.ros import convert
from uav_tracking.ros.bag import read_mission
from uav_tracking.sim.engine import simulate
from uav_tracking.sim.metrics import compute_metrics
from uav_tracking.sim.scenario import load_scenario

from conftest import CONFIG
from ros_helpers import recorded_mission, run_lockstep_mission

DOMAIN = 75

NON_IDEAL = {
    "uav.detection_probability": 0.7,
    "uav.clutter_rate": 2.0,
    "uav.clutter_window": [1500.0, 0.5],
    "uav.outlier_probability": 0.02,
    "uav.outlier_scale": 30.0,
    "uav.measurement_latency": 0.5,
    "uav.radar_period": 0.5,
    "uav2.radar_phase": 0.1,
}


def scenario_file(path, source=CONFIG / "paper_2uav.yaml", **changes):
    """A copy of a scenario file with dotted keys (``uav.clutter_rate``) set in ros__parameters."""
    document = yaml.safe_load(open(source))
    parameters = document["/**"]["ros__parameters"]
    for key, value in changes.items():
        *parents, last = key.split(".")
        node = parameters
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = copy.deepcopy(value)
    with open(path, "w") as handle:
        yaml.safe_dump(document, handle)
    return path


# -- (a) conversions ---------------------------------------------------------------------------
@pytest.mark.parametrize("count", [0, 1, 3])
@pytest.mark.parametrize("labelled", [False, True])
def test_scan_round_trip(count, labelled):
    rng = np.random.default_rng(count)
    detections = np.column_stack([rng.uniform(1.0, 5000.0, count), rng.uniform(-np.pi, np.pi, count)])
    labels = np.arange(count) == 0 if labelled else None
    stamp_ns = 12_345_678_901
    msg = convert.measurement_to_msg(detections, stamp_ns, 2, labels)
    assert list(msg.name) == ["range", "bearing"] * count
    assert len(msg.position) == 2 * count
    assert list(msg.effort) == ([] if not labelled else [1.0 if i == 0 else 0.0 for i in range(count)])
    assert msg.header.frame_id == "uav2/base_link"
    stamp, back, back_labels = convert.msg_to_measurement(msg)
    assert stamp == stamp_ns
    assert back.shape == (count, 2)
    np.testing.assert_array_equal(back, detections)
    if labelled:
        np.testing.assert_array_equal(back_labels, labels)
    else:
        assert back_labels is None


def test_a_single_detection_may_be_given_as_a_pair():
    msg = convert.measurement_to_msg([2000.0, 0.2], 5, 1)
    _, detections, labels = convert.msg_to_measurement(msg)
    np.testing.assert_array_equal(detections, [[2000.0, 0.2]])
    assert labels is None


@pytest.mark.parametrize("names,position,effort,velocity", [
    (["range"], [1.0], [], []),                                    # half a detection
    (["bearing", "range"], [0.1, 1.0], [], []),                   # order
    (["range", "bearing"], [1.0], [], []),                         # too few values
    (["range", "bearing"], [1.0, 0.1, 2.0], [], []),               # too many
    (["range", "bearing", "range", "x"], [1.0, 0.1, 2.0, 0.2], [], []),
    (["range", "bearing"], [1.0, 0.1], [1.0, 0.0], []),            # a label too many
    (["range", "bearing"], [1.0, 0.1], [0.5], []),                 # a label is 0 or 1
    (["range", "bearing"], [1.0, 0.1], [float("nan")], []),
    (["range", "bearing"], [1.0, 0.1], [], [1.0]),                 # no velocity in a scan
    ([], [], [1.0], []),
])
def test_malformed_scans_are_malformed(names, position, effort, velocity):
    msg = convert.measurement_to_msg(np.empty((0, 2)), 0, 1)
    msg.name, msg.position, msg.effort, msg.velocity = names, position, effort, velocity
    with pytest.raises(convert.Malformed):
        convert.msg_to_measurement(msg)


@pytest.mark.parametrize("tentative", [False, True])
def test_estimate_round_trip_keeps_the_tentative_flag(tentative):
    model = load_scenario(CONFIG / "paper_2uav.yaml").agent.estimator.model
    covariance = np.diag([100.0, 4.0, 90.0, 3.0]) + 0.5
    estimate = TargetEstimate(1.5, np.array([2000.0, 4.0, 400.0, 3.0]), covariance, tentative)
    msg = convert.estimate_to_msg(estimate, model, 1_500_000_000)
    assert list(msg.velocity) == ([1.0] if tentative else [])
    assert not convert.is_no_estimate(msg)
    back = convert.msg_to_estimate(msg, model)
    assert back.tentative is tentative and back.stamp == 1.5
    np.testing.assert_array_equal(back.mean, estimate.mean)
    np.testing.assert_array_equal(back.covariance, estimate.covariance)
    msg.velocity = [0.5]
    with pytest.raises(convert.Malformed, match="tentative"):
        convert.msg_to_estimate(msg, model)
    assert convert.is_no_estimate(convert.no_estimate_msg(7))


def test_diagnostics_carry_the_layer_and_the_tracker():
    from types import SimpleNamespace

    decision = SimpleNamespace(mode="mpc", iterations=3, solve_time_s=0.001, safety_intervened=True)
    rejected = SimpleNamespace(measurements=2, reports=0)
    summary = {"gated": 5, "false_detections_used": 1, "track_losses": 2, "reacquisition_times": [3.5, 0.1 + 0.2],
               "late_refiltered": 4, "late_dropped": 0}
    msg = convert.diagnostics_msg(1, decision, rejected, 0, 10, summary)
    values = {kv.key: kv.value for kv in msg.status[0].values}
    assert values["safety_intervened"] == "1" and values["gated"] == "5"
    assert values["reacquisition_times"] == "3.5,0.30000000000000004"
    assert convert.diagnostics_tracking(values) == summary
    empty = convert.diagnostics_msg(1, decision, rejected, 0, 10, dict(summary, reacquisition_times=[]))
    assert convert.diagnostics_tracking({kv.key: kv.value for kv in empty.status[0].values})[
        "reacquisition_times"] == []


# -- (b), (c) lockstep missions equal the simulator ------------------------------------------
def assert_records_equal(from_bag, reference):
    assert from_bag.states.shape == reference.states.shape
    np.testing.assert_array_equal(from_bag.times, reference.times)
    np.testing.assert_array_equal(from_bag.target, reference.target)
    np.testing.assert_array_equal(from_bag.states[:, :, [0, 1, 3, 4]], reference.states[:, :, [0, 1, 3, 4]])
    headings = np.vectorize(transmitted_heading)(reference.states[:, :, 2])     # as the state message holds it
    np.testing.assert_array_equal(from_bag.states[:, :, 2], headings)
    np.testing.assert_array_equal(from_bag.commands, reference.commands)
    np.testing.assert_array_equal(from_bag.estimates, reference.estimates)
    np.testing.assert_array_equal(from_bag.fused_covariances, reference.fused_covariances)
    np.testing.assert_array_equal(from_bag.local_estimates, reference.local_estimates)
    np.testing.assert_array_equal(from_bag.local_covariances, reference.local_covariances)
    np.testing.assert_array_equal(from_bag.interventions, reference.interventions)
    np.testing.assert_array_equal(from_bag.iterations, reference.iterations)
    np.testing.assert_array_equal(from_bag.modes, reference.modes)
    assert from_bag.tracking == reference.tracking
    assert from_bag.rejected_measurements == reference.rejected_measurements


def equal_metrics(from_bag, reference, scenario):
    """The metrics of the bag equal those of the simulator (planner times aside)."""
    a, b = compute_metrics(from_bag, scenario), compute_metrics(reference, scenario)
    for metrics in (a, b):
        metrics.pop("solve_time_ms", None)
        for uav in metrics.get("uavs", []):
            uav.pop("solve_time_ms", None)
    assert a == b


@pytest.fixture(scope="module")
def non_ideal(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sensing")
    path = scenario_file(folder / "s.yaml", duration=40.0, seed=5, **NON_IDEAL)
    bag = folder / "bag"
    recorded_mission(path, bag, DOMAIN, timeout=300.0)
    return path, bag


def test_non_ideal_radar_through_ros_equals_simulate(non_ideal):
    path, bag = non_ideal
    scenario, from_bag = read_mission(bag)
    reference = simulate(load_scenario(path))
    assert from_bag.states.shape == (80, 2, 5)
    # The scenario really exercises what it is about.
    radar = scenario.uavs[1].profile.radar
    assert radar.latency == 0.5 and radar.phase == 0.1 and radar.clutter_rate == 2.0
    assert sum(summary["gated"] for summary in reference.tracking.values()) > 0
    assert np.isnan(reference.local_estimates).any() and not np.isnan(reference.local_estimates).all()
    assert_records_equal(from_bag, reference)
    equal_metrics(from_bag, reference, scenario)


def test_non_ideal_bag_holds_every_scan_stamped_at_its_sensing_time(non_ideal):
    from uav_tracking.ros.bag import TYPESTORE, read_bag

    path, bag = non_ideal
    stamps, counts, labelled = {1: [], 2: []}, [], True
    for topic, msgtype, _, raw in read_bag(bag, {"/uav1/measurement", "/uav2/measurement"}):
        msg = TYPESTORE.deserialize_cdr(raw, msgtype)
        stamps[int(topic[4])].append(convert.to_ns(msg.header.stamp))
        counts.append(len(msg.name) // 2)
        labelled &= len(msg.effort) == len(msg.name) // 2
    # uav1 scans at 0, 0.5, ... and uav2 at 0.1, 0.6, ...: one message per scan, even an empty one.
    assert sorted(stamps[1]) == [500_000_000 * n for n in range(80)]
    assert sorted(stamps[2]) == [100_000_000 + 500_000_000 * n for n in range(79)]
    assert 0 in counts and max(counts) >= 3 and labelled


def test_ideal_radar_through_ros_equals_simulate(tmp_path):
    path = scenario_file(tmp_path / "s.yaml", duration=20.0, seed=6)
    bag = tmp_path / "bag"
    orchestrator = run_lockstep_mission(path, bag, DOMAIN + 1)
    assert orchestrator.exit_code == 0 and not any(orchestrator.barrier.timeouts.values())
    scenario, from_bag = read_mission(bag)
    reference = simulate(load_scenario(path))
    assert not np.isnan(reference.local_estimates[1:]).any()
    assert_records_equal(from_bag, reference)
    equal_metrics(from_bag, reference, scenario)


def test_a_radar_slower_than_the_step_with_a_late_delivery_equals_simulate(tmp_path):
    """Scans every 0.7 s (phase 0.3 on uav1), delivered 1.2 s late: some steps get none, the scans
    cross step boundaries; dense clutter near the target and a short miss limit: false detections
    used, a track lost and reacquired."""
    path = scenario_file(tmp_path / "s.yaml", duration=15.0, seed=8, **{
        "uav.radar_period": 0.7, "uav1.radar_phase": 0.3, "uav.measurement_latency": 1.2,
        "uav.detection_probability": 0.5, "uav.clutter_rate": 4.0, "uav.clutter_window": [300.0, 0.2],
        "estimator.max_misses": 2})
    bag = tmp_path / "bag"
    orchestrator = run_lockstep_mission(path, bag, DOMAIN + 2)
    assert orchestrator.exit_code == 0 and not any(orchestrator.barrier.timeouts.values())
    scenario, from_bag = read_mission(bag)
    reference = simulate(load_scenario(path))
    assert reference.tracking[1]["track_losses"] >= 1 and reference.tracking[1]["reacquisition_times"]
    assert all(summary["false_detections_used"] > 0 for summary in reference.tracking.values())
    assert_records_equal(from_bag, reference)
    equal_metrics(from_bag, reference, scenario)


# -- estimate-only and real time ---------------------------------------------------------------
def test_open_loop_replay_of_a_non_ideal_bag_reproduces_the_local_estimates(non_ideal):
    """estimate_only on the bag's recorded states and scans (latency, clutter): the same local
    estimates as the lockstep run, tentative flags included."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from uav_tracking.ros import qos
    from uav_tracking.ros.bag import TYPESTORE, read_bag
    from uav_tracking.ros.replay import ReplayNode
    from uav_tracking.ros.uav_node import UavNode
    from ros_helpers import add, node_args, ros_context, spin_until

    path, bag = non_ideal
    model = load_scenario(path).agent.estimator.model
    recorded = {}
    for _, msgtype, _, raw in read_bag(bag, {"/uav2/estimate/local"}):
        msg = TYPESTORE.deserialize_cdr(raw, msgtype)
        if not convert.is_no_estimate(msg):
            recorded[convert.to_ns(msg.header.stamp)] = convert.msg_to_estimate(msg, model)
    assert any(e.tentative for e in recorded.values()) and not all(e.tentative for e in recorded.values())

    class Collector(Node):
        def __init__(self, context):
            super().__init__("collector", context=context)
            self.estimates = {}
            self.create_subscription(JointState, "/uav2/estimate/local", lambda msg: self.estimates.__setitem__(
                convert.to_ns(msg.header.stamp), convert.msg_to_estimate(msg, model)), qos.MISSION_DATA)

    with ros_context(DOMAIN + 3) as (context, executor, nodes):
        add(executor, nodes, UavNode(context=context, cli_args=node_args(
            path, "-r", "__ns:=/uav2", "-p", "mode:=estimate_only", "-p", "use_sim_time:=true")))
        collector = add(executor, nodes, Collector(context))
        replay = add(executor, nodes, ReplayNode(bag, rate=10.0, topic_names=["/uav2/odom", "/uav2/measurement"],
                                                 wait_for_subscribers=20.0, context=context))
        spin_until(executor, lambda: replay.finished, 60, "the replay")
        spin_until(executor, lambda: len(collector.estimates) >= len(recorded) - 2, 10, "the estimates")
    # The last two recorded states wait for scans the bag does not hold (delivered after the end).
    assert len(collector.estimates) >= len(recorded) - 2
    for stamp, estimate in collector.estimates.items():
        assert stamp in recorded
        assert estimate.tentative == recorded[stamp].tentative
        np.testing.assert_array_equal(estimate.mean, recorded[stamp].mean)
        np.testing.assert_array_equal(estimate.covariance, recorded[stamp].covariance)


def test_real_time_radar_scans_on_its_schedule_and_delivers_late(tmp_path):
    """Real time (wall clock): the radar scans at its phase and period, publishes each scan its
    latency after the sensing time, and the UAV nodes track from the scans that arrive."""
    import time

    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from uav_tracking.ros import qos
    from uav_tracking.ros.radar_node import RadarNode
    from uav_tracking.ros.target_sim import TargetSimNode
    from uav_tracking.ros.uav_node import UavNode
    from uav_tracking.ros.vehicle_sim import VehicleSimNode
    from ros_helpers import add, node_args, ros_context, spin_until

    path = scenario_file(tmp_path / "s.yaml", duration=30.0, **NON_IDEAL)

    class Listener(Node):
        def __init__(self, context):
            super().__init__("listener", context=context)
            self.scans = {1: [], 2: []}
            for i in (1, 2):
                self.create_subscription(JointState, f"/uav{i}/measurement", lambda msg, i=i: self.scans[i].append(
                    (self.get_clock().now().nanoseconds, *convert.msg_to_measurement(msg))), qos.MISSION_DATA)

    with ros_context(DOMAIN + 4) as (context, executor, nodes):
        realtime = lambda *extra: node_args(path, "-p", "mode:=realtime", *extra)  # noqa: E731
        listener = add(executor, nodes, Listener(context))
        for i in (1, 2):
            add(executor, nodes, VehicleSimNode(context=context, cli_args=realtime("-r", f"__ns:=/uav{i}")))
        uavs = [add(executor, nodes, UavNode(context=context, cli_args=realtime("-r", f"__ns:=/uav{i}")))
                for i in (1, 2)]
        add(executor, nodes, RadarNode(context=context, cli_args=realtime()))
        add(executor, nodes, TargetSimNode(context=context, cli_args=realtime()))
        spin_until(executor, lambda: all(len(v) >= 8 for v in listener.scans.values()), 30, "eight scans per UAV")
        started = time.monotonic()
        spin_until(executor, lambda: time.monotonic() - started > 1.0, 5, "a second more")
    for i, phase_ns in ((1, 0), (2, 100_000_000)):
        scans = listener.scans[i]
        stamps = [stamp for _, stamp, _, _ in scans]
        assert all((stamp - phase_ns) % 500_000_000 == 0 for stamp in stamps)
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
        assert all(arrival - stamp >= 500_000_000 - 20_000_000 for arrival, stamp, _, _ in scans)  # 0.5 s late
        assert all(labels.shape == (len(d),) if len(d) else labels is None for _, _, d, labels in scans)
    assert all(uav.planned_steps >= 8 for uav in uavs)
    assert sum(uav.agent.tracker.counts.gated for uav in uavs) + sum(
        len(d) for scans in listener.scans.values() for _, _, d, _ in scans) > 0
