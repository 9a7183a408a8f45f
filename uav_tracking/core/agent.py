"""One UAV's whole decision for one time step, as a pure object.

The in-process simulator and the ROS node both drive a :class:`UavAgent` the same way, so the
two runners produce the same numbers. Per step k (the paper's data dependencies):

1. ``observe(t_k, scans, x_ik)`` (or ``estimate(t_k, z_ik, x_ik)`` for one detection at t_k):
   the local track, on this UAV's own radar scans only (gated, associated, M-of-N initiated,
   late scans re-filtered: :mod:`.tracking`), predicted to t_k;
2. ``decide(t_k, x_ik, reports)``: fuse the local estimates at t_k of this UAV and its neighbours
   (eqs. 5-6, or covariance intersection), extrapolate the neighbours from their states at t_k and the control sequences they
   published at t_{k-1}, and plan (Algorithm 1, or LVFG). The returned sequence starts with the
   command applied over [t_k, t_{k+1}).

Bad input (non-finite, wrong shape, non-positive-definite covariance, stale stamp, unknown id) is
rejected and counted, never raised: the agent goes on from what it has.

Over 400 lines because it is the one decision of a step that both runners share (local track,
fusion, both methods' glue, the separation layer, wind): one object, so that they stay equal.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import time

import numpy as np

from . import compiled, lvfg
from .compiled import all_finite, estimation as _compiled
from .estimation import (TargetEkf, TargetEstimate, finest_sigma, fuse, is_valid_estimate, predicted,
                         variance_floor)
from .fusion import gate_threshold
from .tracking import Scan, Tracker, TrackerSettings, consistent_estimates, covariance_intersection
from .kinematics import STATE_SIZE, UavLimits, interpolate_heading, rollout, rollout_python
from .lvfg import LvfgSettings
from .motion_models import LinearMotionModel
from .planner import (ObservationPlanner, PlannerSettings, PlanningProblem, initial_sequence, radar_information,
                      shift_sequence)
from .radar import RadarModel, RadarNoise, body_to_world
from .safety import SafetySettings, SeparationLayer
from .vehicle import Odometry
from .wire import MAX_POSITION_M, MAX_SPEED, beyond_any_vehicle
from .wind import WindEstimator, WindSettings

DIRECTIONS = {"auto": 0, "ccw": 1, "cw": -1}
FUSIONS = ("information", "covariance_intersection")
NUMERICAL_FAILURES = (ArithmeticError, ValueError, np.linalg.LinAlgError)


@dataclass(frozen=True)
class UavProfile:
    """What every team member knows of a UAV: its id, airframe limits and radar noise."""

    uav_id: int
    limits: UavLimits
    noise: RadarNoise
    radar: RadarModel | None = None     # misses, clutter, timing (None: the ideal radar of eq. 4)


@dataclass(frozen=True)
class EstimatorSettings:
    model: LinearMotionModel
    initial_velocity_std: float = 10.0
    initial_acceleration_std: float = 1.0
    initial_covariance_diagonal: tuple[float, ...] | None = None
    gate_probability: float = 0.999      # chi-square validation gate P_G
    association: str = "auto"            # pda | nearest | auto (pda when the radar has clutter)
    confirm_hits: int = 2                # M-of-N initiation: M detections ...
    confirm_window: int = 3              # ... within N scans
    max_misses: int = 10                 # consecutive scans without a gated detection: track lost
    oos_window: float = 2.0              # s: late scans within it are re-filtered, older dropped
    fusion: str = "information"          # information (eqs. 5-6) | covariance_intersection

    def tracker_settings(self, radar: RadarModel | None) -> TrackerSettings:
        clutter = 0.0 if radar is None else radar.clutter_density
        association = self.association
        if association == "auto":
            association = "pda" if clutter > 0.0 else "nearest"
        return TrackerSettings(self.gate_probability, association,
                               1.0 if radar is None else radar.detection_probability, clutter,
                               self.confirm_hits, self.confirm_window, self.max_misses,
                               oos_window=self.oos_window)


@dataclass(frozen=True)
class AgentSettings:
    method: str                      # "mpc" or "lvfg"
    time_step: float
    standoff_radius: float
    estimator: EstimatorSettings
    neighbour_max_age: float = 2.0   # s: an older neighbour estimate is not fused
    planner: PlannerSettings = PlannerSettings()
    lvfg: LvfgSettings = LvfgSettings()
    safety: SafetySettings = SafetySettings()
    wind: WindSettings = WindSettings()


@dataclass
class NeighbourReport:
    """What UAV i holds of neighbour j at step k (any part may be missing)."""

    uav_id: int
    state: np.ndarray | None = None               # x_j at t_k (or at state_stamp)
    estimate: TargetEstimate | None = None        # j's local estimate (its own stamp)
    sequence: np.ndarray | None = None            # j's control sequence published at t_{k-1} (or at sequence_stamp)
    orbit_direction: int = 0                      # j's team direction, published with the sequence
    orbit_claim_time: float | None = None         # when that direction was first claimed (s)
    state_stamp: float | None = None              # None: the decision's stamp t_k
    sequence_stamp: float | None = None           # None: t_{k-1}


DECISION_MODES = ("mpc", "direction", "lvfg", "idle", "fallback")
MPC_PASSES = 2          # _mpc may solve twice (the standoff-geometry pass), each capped at max_iterations


@dataclass
class Decision:
    stamp: float
    sequence: np.ndarray              # (N_r, 2), within the limits; row 0 is applied now
    predicted_path: np.ndarray        # (N_r + 1, 2) own positions under the sequence
    fused: TargetEstimate | None
    orbit_direction: int              # the team direction this UAV holds (0: none yet)
    orbit_claim_time: float | None    # when it was first claimed (s)
    mode: str                         # one of DECISION_MODES: "direction" is section 4.4's; "fallback"
                                      # a numerical failure or a non-finite plan
    iterations: int = 0
    solve_time_s: float = 0.0
    safety_intervened: bool = False   # the separation layer replaced the method's sequence

    @property
    def command(self) -> np.ndarray:
        return self.sequence[0]


@dataclass
class RejectionCounts:
    measurements: int = 0
    reports: int = 0
    plans: int = 0
    by_reason: dict = field(default_factory=dict)

    def count(self, kind: str, reason: str) -> None:
        setattr(self, kind, getattr(self, kind) + 1)
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1


class UavAgent:
    """Local EKF, fusion and planner of one UAV."""

    def __init__(self, profile: UavProfile, team: list[UavProfile], settings: AgentSettings):
        if settings.method not in ("mpc", "lvfg"):
            raise ValueError(f"method must be mpc or lvfg, not {settings.method!r}")
        compiled.warn_if_estimation_missing()
        self.profile = profile
        self.settings = settings
        self.team = {member.uav_id: member for member in team}
        self.team[profile.uav_id] = profile
        self.team_ids = sorted(self.team)
        estimator = settings.estimator
        diagonal = estimator.initial_covariance_diagonal
        if estimator.fusion not in FUSIONS:
            raise ValueError(f"estimator.fusion must be one of {FUSIONS}, not {estimator.fusion!r}")

        def new_ekf():
            return TargetEkf(estimator.model, profile.noise, estimator.initial_velocity_std,
                             estimator.initial_acceleration_std,
                             None if diagonal is None else np.diag(diagonal))

        self.tracker = Tracker(new_ekf, estimator.tracker_settings(profile.radar))
        self._positions: list = []      # (stamp, own position, heading) of recent steps, to place scans
        self.wind = WindEstimator(settings.wind)
        self.planner = ObservationPlanner(profile.limits, profile.noise, settings.planner,
                                          settings.time_step, settings.standoff_radius)
        self.rejected = RejectionCounts()
        self.separation = SeparationLayer(profile.limits, settings.safety, settings.time_step,
                                          settings.planner.horizon)
        self._heard: dict[int, NeighbourReport] = {}    # newest valid state (and sequence) of each neighbour
        self._paths: dict = {}
        self._rollout_gains = {uav_id: rollout_gains(member.limits, settings.time_step)
                               for uav_id, member in self.team.items()}
        self._cruise_commands = {uav_id: member.limits.cruise_command()[None]     # a silent neighbour's
                                 for uav_id, member in self.team.items()}
        self._fastest = {uav_id: member.limits.cruise_speed + member.limits.max_speed_change
                         for uav_id, member in self.team.items()}
        self._information: dict[tuple, tuple] = {}      # neighbour ids -> planner.radar_information
        self._information_fusion = estimator.fusion == "information"
        # The estimate's x and y entries (of position, of velocity) as basic slices: views, where
        # the model's index arrays copy.
        self._position_entries = estimator.model.position_entries
        self._velocity_entries = estimator.model.velocity_entries
        # No neighbour's estimate may place the target more precisely than the team's radars can.
        self._variance_floor = variance_floor(estimator.model, finest_sigma(
            [member.noise for member in self.team.values()], settings.standoff_radius), settings.time_step)
        self.safety_interventions = 0
        self.local_estimate: TargetEstimate | None = None
        self.last_sequence: np.ndarray | None = None
        fixed = DIRECTIONS.get(settings.planner.orbit_direction)
        if fixed is None:
            raise ValueError("planner.orbit_direction must be auto, ccw or cw")
        self.team_direction = fixed
        self.claim_time = 0.0 if fixed else None
        self._fixed_direction = fixed != 0
        self._last_stamp = -math.inf

    @property
    def uav_id(self) -> int:
        return self.profile.uav_id

    @property
    def horizon(self) -> int:
        return self.settings.planner.horizon

    # -- step 1: local estimation --------------------------------------------------------------
    def estimate(self, stamp: float, measurement, own_state) -> TargetEstimate | None:
        """Local track step on this UAV's own measurement ``[range, bearing]`` sensed at ``stamp``
        (or None): :meth:`observe` with one scan of one detection."""
        if measurement is not None and not (_as_floats(measurement) is not None and np.shape(measurement) == (2,)):
            self.rejected.count("measurements", "malformed_measurement")
            measurement = None
        return self.observe(stamp, [] if measurement is None else [(stamp, measurement)], own_state)

    def observe(self, stamp: float, scans, own_state) -> TargetEstimate | None:
        """Local track at t_k = ``stamp`` from the scans delivered since the last step.

        ``scans``: [(sensing stamp, detections)] with detections one ``[range, bearing]`` or an
        (m, 2) array, m >= 0, as the radar reports them: the bearing relative to the body x-axis
        (REP 103, counter-clockwise). Each scan is placed at this UAV's position and heading at its
        sensing stamp (interpolated between the steps it falls between), its bearings turned into
        the world frame (eq. 4's beta), and handed to the tracker in stamp order. Malformed
        detections are dropped and counted; so are scans stamped after t_k or before the
        positions this agent remembers.
        """
        if not math.isfinite(stamp) or stamp < self._last_stamp:
            self.rejected.count("measurements", "stale_stamp")
            return self.local_estimate
        self._last_stamp = stamp
        own_state = np.asarray(own_state, dtype=float)
        self._remember_position(stamp, own_state)
        usable = []
        for scan in scans:
            scan_stamp, detections = scan[0], scan[1]
            labels = scan[2] if len(scan) > 2 else None
            detections, labels = self._valid_detections(detections, labels)
            placed = self._pose_at(scan_stamp) if isinstance(scan_stamp, (int, float)) else None
            if placed is None:
                self.rejected.count("measurements", "scan_out_of_window")
                continue
            position, heading = placed
            usable.append((float(scan_stamp), body_to_world(detections, heading), position, labels))
        try:
            with np.errstate(all="ignore"):
                for scan_stamp, detections, position, labels in sorted(usable, key=lambda item: item[0]):
                    self.tracker.process(Scan(scan_stamp, detections, position, labels))
                estimate = self.tracker.estimate_at(stamp, tentative=True)
        except NUMERICAL_FAILURES:
            estimate = None
        if estimate is not None and not (all_finite(estimate.mean) and all_finite(estimate.covariance)):
            estimate = None
        if estimate is None and self.tracker.track is not None:
            self.rejected.count("measurements", "numerical_failure")    # restart from the next scans
            self.tracker.track = None
        self.local_estimate = estimate
        return self.local_estimate

    def _valid_detections(self, detections, labels=None):
        """(the (m, 2) finite detections with a positive range, their labels); the others are
        dropped and counted. ``labels`` (simulated radars only: True for the target) serve only
        to count the false detections the tracker used."""
        array = _as_floats(detections)
        if array is not None and array.shape == (2,):
            array = array[None, :]
        if array is None or array.ndim != 2 or array.shape[1:] != (2,):
            self.rejected.count("measurements", "malformed_measurement")
            return np.empty((0, 2)), None
        good = _usable_detections(array)
        usable = int(np.count_nonzero(good))
        for _ in range(len(array) - usable):
            self.rejected.count("measurements", "malformed_measurement")
        every = usable == len(array)               # the common case: a copy, not a boolean index
        if labels is not None and np.shape(labels) == (len(array),):
            labels = np.array(labels, dtype=bool) if every else np.asarray(labels, dtype=bool)[good]
        else:
            labels = None
        return (array.copy() if every else array[good]), labels

    def note_pose(self, stamp: float, own_state) -> None:
        """Remember this UAV's pose at ``stamp`` between steps (real time: every odometry message),
        so that scans sensed then are placed exactly; one not after the newest remembered: ignored."""
        own_state = np.asarray(own_state, dtype=float)
        if math.isfinite(stamp) and np.isfinite(own_state[:3]).all():
            self._remember_position(stamp, own_state)

    def _remember_position(self, stamp: float, own_state: np.ndarray) -> None:
        if self._positions and stamp <= self._positions[-1][0]:
            return                      # not after the newest pose remembered (real time: one per stamp)
        self._positions.append((stamp, own_state[:2].copy(), float(own_state[2])))
        horizon = stamp - self.tracker.settings.oos_window - self.settings.time_step
        while len(self._positions) > 2 and self._positions[1][0] <= horizon:
            self._positions.pop(0)

    def _pose_at(self, stamp: float):
        """(position, heading) of this UAV at ``stamp``: exact at a step, linear between two."""
        if not math.isfinite(stamp):
            return None
        for (t0, p0, h0), (t1, p1, h1) in zip(self._positions, self._positions[1:]):
            if t0 < stamp < t1:
                fraction = (stamp - t0) / (t1 - t0)
                return p0 + fraction * (p1 - p0), interpolate_heading(h0, h1, fraction)
        for t, p, h in reversed(self._positions):
            if t == stamp:
                return p, h
        return None

    # -- the vehicle ---------------------------------------------------------------------------
    def vehicle_state(self, odometry: Odometry):
        """This UAV's state [x, y, heading, airspeed, turn rate] from its vehicle's odometry, the
        wind estimate updated (:class:`~.wind.WindEstimator`); None (counted) if malformed."""
        if not isinstance(odometry, Odometry) or not odometry.is_finite():
            self.rejected.count("measurements", "malformed_odometry")
            return None
        forward, left = odometry.body_velocity
        self.wind.update(odometry.stamp, odometry.heading, left)
        return np.array([odometry.position[0], odometry.position[1], odometry.heading,
                         self.wind.airspeed(odometry.heading, forward), odometry.yaw_rate])

    def tracking_summary(self) -> dict:
        """The tracker's counts for the metrics: gated detections, false detections used,
        track losses and the times from each loss to the next confirmation."""
        counts = self.tracker.counts
        return {"gated": counts.gated, "false_detections_used": counts.false_used,
                "track_losses": counts.track_losses,
                "reacquisition_times": list(counts.reacquisition_times),
                "late_refiltered": counts.late_refiltered, "late_dropped": counts.late_dropped}

    # -- step 2: fusion and planning -----------------------------------------------------------
    def valid_reports(self, stamp: float, reports) -> list[NeighbourReport]:
        """Reports with their invalid parts removed (each removal counted)."""
        dim = self.settings.estimator.model.dim
        known = []
        for report in reports:
            if report.uav_id not in self.team or report.uav_id == self.uav_id:
                self.rejected.count("reports", "unknown_uav")
            else:
                known.append(report)
        # Every estimate checked at once; the answers in the reports' order.
        checks = iter(self._estimate_checks([r.estimate for r in known if r.estimate is not None], dim))
        previous = stamp - self.settings.time_step
        max_age, horizon = self.settings.neighbour_max_age, self.horizon
        out = []
        for report, clean in zip(known, self._clean_reports(known, stamp, max_age, horizon)):
            if clean is None:
                state, estimate, sequence, direction, claim = self._report_parts(stamp, report, dim, checks)
            else:                               # every other part as it is (the compiled pass): nothing to count
                state, sequence, direction, claim = clean
                estimate = self._report_estimate(stamp, report, dim, checks)
            # Both stamps explicit (the defaults t_k and t_{k-1} written out): a clean report can
            # be held as it is for later decisions (_neighbour_paths).
            state_stamp, sequence_stamp = report.state_stamp, report.sequence_stamp
            out.append(NeighbourReport(report.uav_id, state, estimate, sequence, direction, claim,
                                       stamp if state_stamp is None else state_stamp,
                                       previous if sequence_stamp is None else sequence_stamp))
        unique = {r.uav_id: r for r in out}       # a repeated id counts once (the last report)
        if len(unique) < len(out):
            self.rejected.count("reports", "duplicate_uav")
        return sorted(unique.values(), key=lambda r: r.uav_id)

    def _report_parts(self, stamp, report, dim, checks) -> tuple:
        """(state, estimate, sequence, direction, claim) of one report, each part that fails its
        check dropped (None; direction 0) and counted, in this order."""
        count = self.rejected.count
        state, state_stamp = report.state, report.state_stamp
        if state is not None:
            if state_stamp is not None and not 0.0 <= stamp - state_stamp <= self.settings.neighbour_max_age:
                count("reports", "stale_state")
                state = None
            else:
                state = _finite_floats(state, (STATE_SIZE,))
                if state is None:
                    count("reports", "malformed_state")
        estimate = self._report_estimate(stamp, report, dim, checks)
        sequence = report.sequence
        if sequence is not None:
            sequence = _finite_floats(sequence, (self.horizon, 2))
            if sequence is None:
                count("reports", "malformed_sequence")
        direction, claim = report.orbit_direction, report.orbit_claim_time
        if direction in (-1, 0, 1) and (
                claim is None or (isinstance(claim, (int, float)) and math.isfinite(claim) and claim >= 0.0)):
            direction = int(direction)
            if direction == 0:
                claim = None
        else:
            count("reports", "malformed_direction")
            direction, claim = 0, None
        return state, estimate, sequence, direction, claim

    def _report_estimate(self, stamp, report, dim, checks):
        """The report's estimate brought to ``stamp`` (:meth:`_neighbour_estimate`, its check the
        next of ``checks``), or None."""
        estimate = report.estimate
        return None if estimate is None else self._neighbour_estimate(stamp, estimate, dim, next(checks))

    @staticmethod
    def _clean_reports(reports, stamp, max_age, horizon) -> list:
        """For each report, (state, sequence, direction, claim) if its state, sequence and
        direction pass valid_reports' checks as they are (one compiled pass:
        test_agent.py holds it to the checks), else None (those are checked one by one). A
        stamp that is no float, or anything the pass raises, leaves every report to the checks,
        which then count and raise as they would have."""
        if reports and compiled.clean_reports_kernel is not None and type(stamp) is float \
                and type(max_age) is float:
            try:
                return compiled.clean_reports_kernel(reports, stamp, max_age, STATE_SIZE, horizon, NeighbourReport)
            except Exception:               # noqa: BLE001 - the checks one by one say what is wrong, in order
                pass
        return [None] * len(reports)

    def _neighbour_estimate(self, stamp, estimate, dim, check=None):
        """A neighbour's estimate brought to ``stamp``, or None (counted) if unusable: malformed,
        a mean no target has (:func:`~.wire.beyond_any_vehicle`, the bound the ROS conversion
        applies too, so that lockstep and the simulator drop the same estimates), or a variance
        below what the team's radars resolve (:func:`~.estimation.variance_floor`: it would take
        the fusion over whatever the others say). ``check``: its :meth:`_estimate_check`, if known."""
        if check is None:
            check = self._estimate_check(estimate, dim)
        if check:
            overconfident = check == 1 and is_valid_estimate(estimate, dim)
            self.rejected.count("reports", "overconfident_estimate" if overconfident else "malformed_estimate")
            return None
        brought, reason = self._estimate_at(stamp, estimate)
        if brought is None:
            self.rejected.count("reports", reason)
        return brought

    def _estimate_check(self, estimate, dim) -> int:
        """0 for a usable neighbour estimate, 1 if it is no valid estimate (variance floor
        included), 2 if valid but :meth:`_beyond_any_target`."""
        if not is_valid_estimate(estimate, dim, self._variance_floor):
            return 1
        return 2 if self._beyond_any_target(estimate) else 0

    def _estimate_checks(self, estimates, dim) -> list[int]:
        """:meth:`_estimate_check` of each estimate, in one compiled pass where it runs (the same
        answers: test_compiled_estimation.py); the estimates it does not take are checked here."""
        codes = [None] * len(estimates)
        floor = self._variance_floor
        if estimates and _compiled is not None and floor.compiled is not None:
            try:
                codes = _compiled.estimate_checks(estimates, dim, floor.compiled, self.settings.estimator.model.axis_size,
                                                  MAX_POSITION_M, MAX_SPEED)
            except compiled.NOT_COMPILED:
                pass
        return [self._estimate_check(e, dim) if code is None else code for e, code in zip(estimates, codes)]

    def _beyond_any_target(self, estimate) -> bool:
        axis = self.settings.estimator.model.axis_size
        mean = np.asarray(estimate.mean).tolist()
        return beyond_any_vehicle((mean[0], mean[axis]), (mean[1], mean[axis + 1]), 0.0) is not None

    def _estimate_at(self, stamp, estimate):
        """(estimate predicted to ``stamp``, None) or (None, reason) if from the future or too old."""
        age = stamp - estimate.stamp
        if age < 0.0:
            return None, "future_estimate"
        if age > self.settings.neighbour_max_age:
            return None, "stale_estimate"
        if age == 0.0:
            return estimate, None
        return predicted(estimate, self.settings.estimator.model, stamp), None

    def decide(self, stamp: float, own_state, reports=(), fallback: TargetEstimate | None = None) -> Decision:
        """Fuse, then plan this UAV's control sequence for step k.

        ``fallback``: a neighbour's fused estimate (real time), taken in place of the fusion while
        this UAV has no confirmed track of its own (after a restart), if valid and fresh.
        """
        own_state = np.asarray(own_state, dtype=float)
        self._stamp = stamp
        self._paths = {}                 # this decision's neighbour paths (see _extrapolated)
        reports = self.valid_reports(stamp, reports)
        if fallback is not None and (self.local_estimate is None or self.local_estimate.tentative):
            fallback = self._neighbour_estimate(stamp, fallback, self.settings.estimator.model.dim)
        else:
            fallback = None
        estimates = [r.estimate for r in reports if r.estimate is not None]
        own = None if self.local_estimate is None else self._estimate_at(stamp, self.local_estimate)[0]
        if own is not None:
            estimates.insert(0, own)
        agreed = None          # the common case's agreement and fusion in one call (None: the general way)
        if len(estimates) > 1 or any(e.tentative for e in estimates):
            if fallback is None and self._information_fusion and _compiled is not None:
                agreed = _compiled.fuse_if_all_agree(
                    estimates, *self.settings.estimator.model.position_index,
                    gate_threshold(self.settings.estimator.gate_probability))
            if agreed is None:
                estimates = consistent_estimates(estimates, self.settings.estimator.gate_probability,
                                                 self.settings.estimator.model.position_index)
        if not self._fixed_direction and self.settings.planner.consistent_direction:
            self._adopt_team_direction(reports)
        with np.errstate(all="ignore"):     # one context (entering one costs ~2 us) for the plan, the layer, the path
            started = time.perf_counter()
            try:
                if agreed is not None:                      # fuse's numbers (test_compiled_estimation.py)
                    if agreed is False:
                        raise np.linalg.LinAlgError("Singular matrix")      # where fuse raises it
                    fused = TargetEstimate(estimates[0].stamp, *agreed)
                else:
                    fused = fallback if fallback is not None else (self._fuse(estimates) if estimates else None)
                if fused is not None and not all_finite(fused.mean):
                    fused = None
                if fused is None:
                    sequence, mode, iterations = initial_sequence(self.profile.limits, self.horizon), "idle", 0
                elif self.settings.method == "lvfg":
                    sequence, mode, iterations = self._lvfg(own_state, fused, reports), "lvfg", 0
                else:
                    sequence, mode, iterations = self._mpc(own_state, fused, reports)
            except NUMERICAL_FAILURES:
                fused, sequence, mode, iterations = None, np.full((self.horizon, 2), np.nan), "fallback", 0
            elapsed = time.perf_counter() - started
            if not all_finite(sequence):        # e.g. an absurd own state: never publish it
                self.rejected.count("plans", "non_finite_plan")
                sequence, mode = initial_sequence(self.profile.limits, self.horizon), "fallback"
            # The planner's own choice is its next warm start, whatever the separation layer makes
            # of it: the layer filters what is flown, it does not steer the optimisation's path.
            self.last_sequence = sequence
            intervened = False
            if self.settings.safety.enabled:
                try:
                    outcome = self.separation.choose(own_state, sequence,
                                                     self._neighbour_paths(stamp, own_state, reports))
                    sequence, intervened = outcome.sequence, outcome.changed
                except NUMERICAL_FAILURES:
                    self.rejected.count("plans", "separation_check_failed")
                self.safety_interventions += int(intervened)
            path = rollout(own_state, sequence, self.profile.limits, self.settings.time_step)[:, :2]
            if not self.wind.calm:       # the ground track: the air path carried by the wind
                path = path + self._wind_drift(len(path))
            if not all_finite(path):
                path = np.tile(np.nan_to_num(own_state[:2], nan=0.0, posinf=0.0, neginf=0.0), (self.horizon + 1, 1))
        return Decision(stamp, sequence, path, fused, self.team_direction, self.claim_time, mode,
                        iterations, elapsed, intervened)

    # -- helpers ------------------------------------------------------------------------------
    def _fuse(self, estimates: list[TargetEstimate]) -> TargetEstimate:
        """Information fusion (eqs. 5-6) or covariance intersection (determinant criterion)."""
        if self.settings.estimator.fusion == "information" or len(estimates) == 1:
            return fuse(estimates)
        mean, covariance, _ = covariance_intersection([e.mean for e in estimates],
                                                      [e.covariance for e in estimates])
        return TargetEstimate(estimates[0].stamp, mean, covariance)

    def _target(self, fused: TargetEstimate):
        """The target's position and its velocity relative to the air mass (the target's minus
        the wind this UAV uses): both methods plan in the frame that drifts with the air, where
        the UAV flies eq. (1) exactly."""
        velocity = fused.mean[self._velocity_entries]
        if not self.wind.calm:
            velocity = velocity - self.wind.estimate
        return fused.mean[self._position_entries], velocity

    def _in_air_frame(self, positions: np.ndarray) -> np.ndarray:
        """Ground positions at t_k, t_k + Ts, ... as seen from the air mass (anchored at t_k)."""
        if self.wind.calm:
            return positions
        return positions - self._wind_drift(len(positions))

    def _wind_drift(self, n: int) -> np.ndarray:
        """(n, 2): how far the air mass carries a point in 0, Ts, ..., (n - 1) Ts (this UAV's wind)."""
        return self.settings.time_step * np.arange(n)[:, None] * self.wind.estimate

    def _adopt_team_direction(self, reports) -> None:
        """The team direction is that of the first UAV to come within r_d + r_turn (section 4.4):
        the earliest claim this UAV has heard of, ties going to the lowest UAV id."""
        claims = [(r.orbit_claim_time, r.uav_id, r.orbit_direction) for r in reports
                  if r.orbit_direction != 0 and r.orbit_claim_time is not None]
        if self.team_direction != 0:
            claims.append((self.claim_time, self.uav_id, self.team_direction))
        if claims:
            self.claim_time, _, self.team_direction = min(claims)

    def _lvfg(self, own_state, fused, reports) -> np.ndarray:
        """LVFG with phase keeping over the current team: this UAV and the neighbours it hears from
        (a neighbour silent for longer than ``neighbour_max_age`` has left the team)."""
        limits = self.profile.limits
        settings = self.settings.lvfg
        target_position, target_velocity = self._target(fused)
        direction = settings.orbit_direction
        speed = limits.cruise_speed
        heard = {r.uav_id: r.state for r in reports if r.state is not None}
        team = sorted([self.uav_id, *heard])
        position = team.index(self.uav_id)
        if position + 1 < len(team):
            spacing = lvfg.phase_spacing(settings, len(team))
            speed = lvfg.relative_speed(own_state[:2], heard[team[position + 1]][:2], target_position,
                                        direction, spacing, limits, settings.phase_gain)
        command = lvfg.guidance_command(own_state, target_position, target_velocity,
                                        self.settings.standoff_radius, direction, limits,
                                        settings.heading_gain, speed)
        return np.tile(command, (self.horizon, 1))

    def _neighbour_paths(self, stamp, own_state, reports) -> list:
        """[(path over the layer's look-ahead, fastest speed, age)] of the neighbours to avoid:
        the newest valid state each one sent, up to ``safety.max_age`` old (a neighbour whose
        messages stopped is still avoided, with a margin that grows with the age)."""
        heard = self._heard
        for report in reports:              # valid_reports' reports: their stamps are explicit
            if report.state is None:
                continue
            if report.sequence is not None:
                heard[report.uav_id] = report
            else:                               # the state is new, the sequence the one held
                held = heard.get(report.uav_id)
                heard[report.uav_id] = NeighbourReport(
                    report.uav_id, report.state, sequence=None if held is None else held.sequence,
                    state_stamp=report.state_stamp, sequence_stamp=None if held is None else held.sequence_stamp)
        max_age = self.settings.safety.max_age
        candidates, states, fastest, ages = [], [], [], []
        for uav_id, held in sorted(heard.items()):
            age = stamp - held.state_stamp
            if 0.0 <= age <= max_age:
                candidates.append(held)
                states.append(held.state)
                fastest.append(self._fastest[uav_id])
                ages.append(age)
        if not candidates:
            return []
        requests, kept = [], []
        for held, their_fastest, age, near in zip(candidates, fastest, ages,
                                                  self.separation.may_conflict_each(own_state, states, fastest, ages)):
            if near:                      # else too far to matter: no rollout (the hot path)
                requests.append((held.state_stamp, held, self.team[held.uav_id]))
                kept.append((their_fastest, age))
        if not requests:
            return []
        paths = self._extrapolated(requests, self.separation.steps)
        return [(path, their_fastest, age) for path, (their_fastest, age) in zip(paths, kept)]

    def _extrapolated(self, requests, steps=None):
        """The positions (steps + 1, 2) over the horizon from t_k of each neighbour of ``requests``
        [(state stamp, report, team member)], from its newest state and sequence: an (M, steps + 1,
        2) array, or a list of them where some were rolled out before in this decision.

        Without faults (state at t_k, sequence from t_{k-1}) this is the warm start's shift of
        section 4.3; an older state is rolled forward by the same commands first. In wind the
        positions are those seen from the air mass at t_k (the air path shifted by the wind's
        drift since the state's stamp), the frame the planner and the separation layer use.
        """
        ts = self.settings.time_step
        steps = self.horizon if steps is None else steps
        now = self._stamp
        # The planner and the separation layer ask for the same neighbour from the same state and
        # sequence: it is rolled out once per decision, over the longer of their spans (a rollout
        # is sequential, so the shorter path is the longer one's first rows, bit for bit). Only
        # the separation layer asks again: without it nothing is held.
        cache = self._paths if self.settings.safety.enabled else None
        paths = []
        missing, states, commands, settings = [], [], [], []       # the neighbours not rolled out yet
        for state_stamp, report, member in requests:
            sent = stamp_of(report.sequence_stamp, now - ts)
            key = None
            if cache is not None:
                key = (report.uav_id, state_stamp, sent, id(report.state), id(report.sequence))
                held = cache.get(key)        # (path, state, sequence): the last two keep the ids valid
                if held is not None and len(held[0]) > steps:
                    paths.append(held[0][:steps + 1])
                    continue
            missing.append((len(paths), key, state_stamp, report))
            paths.append(None)
            states.append(report.state)
            if report.sequence is None:
                commands.append(self._cruise_commands[report.uav_id])
                first = 0
            else:
                commands.append(report.sequence)
                first = int(round((state_stamp - sent) / ts))      # the state's command
            settings.append((first, int(round((now - state_stamp) / ts)), *self._rollout_gains[report.uav_id]))
        if not missing:
            return paths
        span = max(steps, self.separation.steps if self.settings.safety.enabled else 0)
        rolled = rolled_out_paths(states, commands, settings, span, ts)
        if not self.wind.calm:
            for row, (_, _, state_stamp, _) in enumerate(missing):
                if now != state_stamp:
                    rolled[row] += (now - state_stamp) * self.wind.estimate
        if cache is not None:
            rolled.flags.writeable = False
            for row, (index, key, _, report) in enumerate(missing):
                cache[key] = (rolled[row], report.state, report.sequence)
        if len(missing) == len(paths):
            return rolled[:, :steps + 1]
        for row, (index, _, _, _) in enumerate(missing):
            paths[index] = rolled[row, :steps + 1]
        return paths

    def _mpc(self, own_state, fused, reports):
        limits = self.profile.limits
        settings = self.settings
        target_position, target_velocity = self._target(fused)
        warm = (initial_sequence(limits, self.horizon) if self.last_sequence is None
                else shift_sequence(self.last_sequence))
        # Section 4.4 / Step 1: consistent circular direction.
        distance = compiled.hypot(float(target_position[0]) - float(own_state[0]),
                                  float(target_position[1]) - float(own_state[1]))     # np.hypot's number
        threshold = settings.standoff_radius + limits.turning_radius(own_state[3])
        if settings.planner.consistent_direction and distance <= threshold:
            own_direction = lvfg.orbit_direction(own_state, target_position, target_velocity)
            if self.team_direction == 0:
                self.team_direction, self.claim_time = own_direction, self._stamp
            elif own_direction != self.team_direction:
                sequence = warm.copy()
                sequence[:, 1] = 0.0
                sequence[0, 1] = lvfg.guidance_command(
                    own_state, target_position, target_velocity, settings.standoff_radius,
                    self.team_direction, limits, settings.lvfg.heading_gain)[1]
                return limits.clip(sequence), "direction", 0
        # Steps 2-7.
        target_positions = self._in_air_frame(settings.estimator.model.extrapolate_positions(
            fused.mean, settings.time_step, self.horizon))
        requests, neighbour_noises, ids = [], [], []
        for report in reports:
            if report.state is not None:
                member = self.team[report.uav_id]
                requests.append((stamp_of(report.state_stamp, self._stamp), report, member))
                neighbour_noises.append(member.noise)
                ids.append(report.uav_id)
        neighbour_positions = self._extrapolated(requests)
        geometry = settings.planner.objective == "standoff_geometry"
        ids = tuple(ids)
        information = self._information.get(ids)          # the same few neighbour sets, step after step
        if information is None:
            if len(self._information) >= 64:
                self._information.clear()
            information = self._information[ids] = radar_information(neighbour_noises)
        if not geometry:
            sequence, iterations = self.planner.plan(own_state, warm, target_positions, neighbour_positions,
                                                     neighbour_noises, information)
            return sequence, "mpc", iterations
        problem = PlanningProblem.build(target_positions, neighbour_positions, neighbour_noises,
                                        settings.standoff_radius, information)
        result = self.planner.solve(own_state, warm, problem)
        if distance <= threshold:
            extra = self.planner.geometry_pass(own_state, result.sequence, problem)
            return extra.sequence, "mpc", result.iterations + extra.iterations
        return result.sequence, "mpc", result.iterations


def rolled_out_paths(states, commands, settings, span: int, ts: float) -> np.ndarray:
    """(M, span + 1, 2): for each neighbour m, the positions at steps lag .. lag + span of the
    rollout (eq. 1) from ``states[m]`` under the commands ``commands[m][first + l]`` (the last one
    held beyond them), each clipped to the box of eqs. (2)-(3) (a real neighbour flies within it),
    with ``settings[m]`` = (first, lag, *:func:`rollout_gains`)."""
    if compiled.extrapolated_positions_kernel is not None:
        try:
            return compiled.extrapolated_positions_kernel(states, commands, settings, span, ts)
        except compiled.NOT_COMPILED:          # e.g. a state or sequence not of float64
            pass
    paths = np.empty((len(states), span + 1, 2))
    for row, (state, sequence, (first, lag, speed_gain, turn_gain, speed_low, speed_high, max_turn_rate)) \
            in enumerate(zip(states, commands, settings)):
        sequence = np.asarray(sequence, dtype=float)
        chosen = sequence[np.clip(np.arange(first, first + lag + span), 0, len(sequence) - 1)]
        clipped = np.empty_like(chosen)          # UavLimits.clip's operations
        np.minimum(np.maximum(chosen[:, 0], speed_low), speed_high, out=clipped[:, 0])
        np.minimum(np.maximum(chosen[:, 1], -max_turn_rate), max_turn_rate, out=clipped[:, 1])
        paths[row] = rollout_python(state, clipped, speed_gain, turn_gain, ts)[lag:, :2]    # eq. (1)
    return paths


def rollout_gains(limits: UavLimits, ts: float) -> tuple:
    """(speed gain, turn gain, lowest and highest speed, fastest turn) of eqs. (1)-(3) at ``ts``:
    what :func:`rolled_out_paths` needs of one airframe."""
    return (ts / limits.speed_time_constant, ts / limits.turn_rate_time_constant,
            limits.cruise_speed - limits.max_speed_change, limits.cruise_speed + limits.max_speed_change,
            limits.max_turn_rate)


def _usable_detections(array: np.ndarray) -> np.ndarray:
    """Which (m, 2) detections have a finite range and bearing and a positive range (bool array)."""
    if compiled.usable_detections_kernel is not None and array.dtype == np.float64:
        return compiled.usable_detections_kernel(array)
    return np.all(np.isfinite(array), axis=1) & (array[:, 0] > 0.0) if len(array) else np.zeros(0, bool)


def stamp_of(stamp, default):
    return default if stamp is None else stamp


def _finite_floats(value, shape: tuple) -> np.ndarray | None:
    """``value`` as a float array of ``shape`` with every entry finite, or None."""
    array = _as_floats(value)
    return array if array is not None and array.shape == shape and all_finite(array) else None


def _as_floats(value) -> np.ndarray | None:
    """``value`` as a float array, or None if it is not numbers (strings, objects, ragged lists)."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):      # OverflowError: an int beyond any float
        return None
    return array if array.dtype.kind == "f" else None
