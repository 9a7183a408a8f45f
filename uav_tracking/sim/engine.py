"""The in-process lockstep simulator: N agents, the target and the radars wired directly.

It follows the data dependencies of the ROS graph step by step (see :mod:`uav_tracking.core.agent`):
at t_k every vehicle reports its odometry, from which its agent takes its state; every radar
senses from the odometry (the UAV's pose as the radar node sees it); every UAV updates its local
track, then fuses and plans from its neighbours' states and local estimates at t_k and their
control sequences from t_{k-1}; then every vehicle flies its command (and the wind) and the
target advances to t_{k+1}. The vehicles (:class:`~uav_tracking.core.vehicle.SimulatedVehicle`)
are apart from the agents, as the ``vehicle_sim`` nodes are apart from the ``uav_node`` s.
"""
from __future__ import annotations

import time

import numpy as np

from ..core.agent import UavAgent
from ..core.faults import KINDS, Holdings, LinkModel
from ..core.kinematics import interpolate_heading
from ..core.vehicle import SimulatedVehicle
from ..core.wind import WindField
from ..core.radar import (RadarModel, clutter_stream, delivery_step, measurement_stream, radar_scan,
                          sensing_times_ns)
from ..core.wire import seconds, step_stamp_ns, transmitted_state
from .record import MissionRecord
from .scenario import Scenario
from .target import make_target


def build_agents(scenario: Scenario) -> list[UavAgent]:
    team = scenario.team
    return [UavAgent(uav.profile, team, scenario.agent) for uav in scenario.uavs]


def wind_field(scenario: Scenario) -> WindField | None:
    """The mission's wind (None in calm air), the same for every vehicle and in every runner."""
    wind = scenario.agent.wind
    return None if wind.calm else WindField(wind, scenario.seed, scenario.time_step)


def build_vehicle(scenario: Scenario, uav, wind: WindField | None = None) -> SimulatedVehicle:
    return SimulatedVehicle(uav.initial_state, uav.profile.limits,
                            wind if wind is not None else wind_field(scenario), scenario.time_step)


def radar_pose(odometry) -> np.ndarray:
    """[x, y, heading] of a UAV as its radar places it: from its odometry."""
    return np.array([odometry.position[0], odometry.position[1], odometry.heading])


_NOT_SENT = object()      # a step whose message was never sent (a lost sender's)


class Mailboxes:
    """The messages every UAV sent, and what each receiver holds of them (see :class:`Holdings`)."""

    def __init__(self, link: LinkModel, ids):
        self.sent = {j: {kind: {} for kind in KINDS} for j in ids}          # sender -> kind -> step -> payload
        self.holdings = {i: Holdings(link, i, [j for j in ids if j != i]) for i in ids}

    def send(self, sender, kind, step, payload):
        self.sent[sender][kind][step] = payload

    def deliver(self, receiver, step) -> Holdings:
        """Bring the receiver's holdings up to ``step``."""
        holdings = self.holdings[receiver]
        sent = self.sent
        for (sender, kind), sent_step in holdings.due(step).items():
            payload = sent[sender][kind].get(sent_step, _NOT_SENT)
            if payload is not _NOT_SENT:
                holdings.take(sender, kind, sent_step, payload)
        return holdings


def simulate(scenario: Scenario, progress=None, measurement_noise: bool = True) -> MissionRecord:
    """Run one mission; ``progress(k, n_steps)`` is called every step if given.

    With ``measurement_noise=False`` the radars return exact range and bearing (used to check
    that trajectories depend on the sensors only through their FIM).
    """
    agents = build_agents(scenario)   # in id order, like the ROS node's reports
    target = make_target(scenario)
    n_uavs, n_steps, ts = len(agents), scenario.n_steps, scenario.time_step
    streams = [measurement_stream(scenario.seed, uav.profile.uav_id) for uav in scenario.uavs]
    clutter_streams = [clutter_stream(scenario.seed, uav.profile.uav_id) for uav in scenario.uavs]
    radars = [uav.profile.radar or RadarModel(uav.profile.noise) for uav in scenario.uavs]
    pending = [[] for _ in agents]              # scans sensed, not yet delivered: (step, sense ns, detections)
    previous_truth, previous_poses = None, None
    wind = wind_field(scenario)
    vehicles = [build_vehicle(scenario, uav, wind) for uav in scenario.uavs]
    states = [None] * n_uavs
    poses = [None] * n_uavs
    ids = [uav.profile.uav_id for uav in scenario.uavs]
    record = MissionRecord(
        scenario.method, scenario.seed, ids, np.array([seconds(step_stamp_ns(k, ts)) for k in range(n_steps)]),
        np.empty((n_steps, n_uavs, 5)), np.empty((n_steps, n_uavs, 2)), np.empty((n_steps, 2)),
        np.full((n_steps, n_uavs, 2), np.nan), np.zeros((n_steps, n_uavs)),
        np.zeros((n_steps, n_uavs), dtype=int), np.empty((n_steps, n_uavs), dtype=object))
    record.allocate_estimator_arrays()
    record.agent_steps = np.full((n_steps, n_uavs), np.nan)
    clock = time.perf_counter
    model = scenario.agent.estimator.model
    # The position entries and their 2x2 covariance block as basic slices (views: no copy made by
    # fancy indexing on every record).
    position, position_block = model.position_entries, model.position_block_entries
    link = LinkModel(scenario.faults, scenario.seed, ts)
    mail = Mailboxes(link, ids)
    stamps = {}
    for k in range(n_steps):
        t = seconds(step_stamp_ns(k, ts))
        stamps[k] = t
        truth = target.position
        alive = [link.alive(uav_id, k) for uav_id in ids]
        for i, agent in enumerate(agents):
            if not alive[i]:
                continue
            odometry = vehicles[i].odometry(t)
            states[i] = agent.vehicle_state(odometry)
            poses[i] = radar_pose(odometry)
            scans = sense(radars[i], ts, k, truth, poses[i], previous_truth,
                          None if previous_poses is None else previous_poses[i],
                          streams[i], clutter_streams[i], measurement_noise)
            pending[i].extend(scans)
            due = sorted((scan for scan in pending[i] if scan[0] <= k), key=lambda scan: scan[1])
            pending[i] = [scan for scan in pending[i] if scan[0] > k]
            delivered = [(seconds(sense_ns), detections, labels) for _, sense_ns, detections, labels in due]
            started = clock()
            estimate = agent.observe(t, delivered, states[i])
            record.agent_steps[k, i] = clock() - started
            if estimate is not None and not estimate.tentative:
                record.local_estimates[k, i] = estimate.mean[position]
                record.local_covariances[k, i] = estimate.covariance[position_block]
            if estimate is not None and estimate.stamp != t:
                estimate = None                  # as the ROS node: "no estimate at t_k"
            mail.send(ids[i], "state", k, transmitted_state(states[i]))
            mail.send(ids[i], "estimate", k, estimate)
        decisions = [None] * n_uavs
        for i, agent in enumerate(agents):
            if not alive[i]:
                continue
            reports = mail.deliver(ids[i], k).reports(stamps.__getitem__)
            started = clock()
            decisions[i] = agent.decide(t, states[i], reports)
            record.agent_steps[k, i] += clock() - started
        record.target[k] = truth
        previous_truth, previous_poses = truth, list(poses)
        for i, decision in enumerate(decisions):
            if decision is None:
                record.states[k, i] = np.nan
                record.commands[k, i] = np.nan
                record.modes[k, i] = "lost"
                continue
            record.states[k, i] = states[i]
            record.commands[k, i] = decision.command
            if decision.fused is not None:
                record.estimates[k, i] = decision.fused.mean[position]
                record.fused_covariances[k, i] = decision.fused.covariance[position_block]
            record.interventions[k, i] = decision.safety_intervened
            record.solve_times[k, i] = decision.solve_time_s
            record.iterations[k, i] = decision.iterations
            record.modes[k, i] = decision.mode
            mail.send(ids[i], "sequence", k, (decision.sequence, decision.orbit_direction,
                                               decision.orbit_claim_time))
            vehicles[i].advance(decision.command, t, ts)
        target.advance()
        if progress is not None:
            progress(k + 1, n_steps)
    record.rejected_measurements = {agent.uav_id: agent.rejected.measurements for agent in agents}
    record.tracking = {agent.uav_id: agent.tracking_summary() for agent in agents}
    return record


def sense(radar: RadarModel, time_step: float, step: int, truth, pose, previous_truth, previous_pose,
          noise_stream, clutter_rng, measurement_noise=True) -> list:
    """The scans a UAV's radar senses in (t_{k-1}, t_k]: [(delivery step, sense ns, detections,
    is_target labels)] (the labels only count the false detections the tracker used), bearings
    in the body frame of the UAV's ``pose`` [x, y, heading] at the sensing time.

    At a step time the target and the UAV are where they are; between two steps both are
    interpolated linearly, the heading along the shorter turn (the scan's stamp is its sensing
    time, the delivery ``latency`` later).
    """
    step_ns = step_stamp_ns(1, time_step)
    now_ns = step * step_ns
    out = []
    for sense_ns in sensing_times_ns(radar, time_step, now_ns - step_ns, now_ns):
        if sense_ns == now_ns or previous_pose is None:
            target_at, uav_at, heading = truth, pose[:2], float(pose[2])
        else:
            fraction = (sense_ns - (now_ns - step_ns)) / step_ns
            target_at = previous_truth + fraction * (np.asarray(truth) - previous_truth)
            uav_at = previous_pose[:2] + fraction * (pose[:2] - previous_pose[:2])
            heading = interpolate_heading(float(previous_pose[2]), float(pose[2]), fraction)
        detections, labels = radar_scan(radar, target_at, uav_at, noise_stream, clutter_rng,
                                        noise_free=not measurement_noise, heading=heading)
        out.append((delivery_step(sense_ns, radar.latency, step_ns), sense_ns, detections, labels))
    return out
