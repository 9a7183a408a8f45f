"""Tracking with a radar as it is: gating, association, track management, late scans.

The paper's radar always detects, never lies and reports exactly at t_k; a real one misses,
reports clutter and gross outliers, and delivers late. :class:`Tracker` wraps the local EKF of
:mod:`.estimation` (whose update it reproduces exactly on a lone, validated detection) with:

- a chi-square validation gate on each detection: ``nu^T S^-1 nu <= chi2_2(P_G)``
  (:func:`gate_threshold`), with the bearing innovation wrapped to (-pi, pi];
- data association among the gated detections: the probabilistic data association filter
  (:func:`pda_update`, Bar-Shalom and Li) with detection probability P_D and clutter density
  lambda, or the nearest detection by Mahalanobis distance;
- M-of-N initiation: every detection outside the confirmed track's gate (or every detection
  while there is none) starts a tentative track; a tentative track that collects ``confirm_hits``
  gated detections within ``confirm_window`` scans is confirmed, one that cannot is deleted. So
  neither a lone outlier nor a lone false detection can start the track;
- loss: after ``max_misses`` consecutive scans without a gated detection, or when the position
  standard deviation exceeds ``max_position_std``, the track is declared lost and initiation
  starts again;
- out-of-sequence scans: scans are processed in stamp order; one older than the newest processed
  but within ``oos_window`` seconds is handled by restoring the tracker as it was before that
  stamp and re-filtering the buffered scans in order (so the result equals filtering in order);
  older ones are dropped and counted.

Everything here is deterministic: ties go to the lowest detection index.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from .association import mahalanobis_squared, pda_update, pda_weights, wrapped_innovations
from .compiled import NOT_COMPILED, gate as _compiled_gate, nearest_update as _compiled_nearest_update
from .estimation import TargetEkf, TargetEstimate, innovation_covariance, predicted
from .fusion import consistent_estimates as consistent_estimates          # re-exported (agent, tests)
from .fusion import gate_threshold as gate_threshold                      # re-exported (tests)
from .fusion import covariance_intersection as covariance_intersection
from .radar import measure, measurement_jacobian

ASSOCIATIONS = ("pda", "nearest")
_NO_DETECTIONS = np.empty((0, 2))


@dataclass(frozen=True)
class TrackerSettings:
    """Gate, association and track management (the scenario's ``estimator.*`` keys)."""

    gate_probability: float = 0.999
    association: str = "nearest"          # "pda" or "nearest"
    detection_probability: float = 1.0    # P_D of this UAV's radar (for PDA)
    clutter_density: float = 0.0          # false detections per m of range and rad of bearing
    confirm_hits: int = 2                 # M of M-of-N initiation
    confirm_window: int = 3               # N of M-of-N initiation (scans)
    max_misses: int = 10                  # consecutive scans without a gated detection: lost
    max_position_std: float = math.inf    # m: a larger position sigma means lost
    oos_window: float = 2.0               # s: how late a scan may be and still be re-filtered
    max_tentative: int = 8                # tentative tracks kept at once (the oldest first)


@dataclass(frozen=True)
class Scan:
    """One radar scan: zero or more [range, bearing] detections (bearing in the world frame, ENU),
    sensed at ``stamp`` from ``uav_position``."""

    stamp: float
    detections: np.ndarray                # (m, 2)
    uav_position: np.ndarray              # (2,)
    labels: np.ndarray | None = None      # (m,) True for the target: simulation only, for counting


@dataclass
class TrackerCounts:
    gated: int = 0                 # detections the validation gate rejected
    updates: int = 0               # scans that updated the confirmed track
    misses: int = 0                # scans with no gated detection for the confirmed track
    track_losses: int = 0
    confirmations: int = 0
    late_refiltered: int = 0       # out-of-sequence scans handled by re-filtering
    late_dropped: int = 0          # scans older than the re-filtering window
    false_used: int = 0            # updates whose heaviest detection was clutter (known in simulation)
    reacquisition_times: list = field(default_factory=list)    # s from a loss to the next confirmation

    def copy(self) -> "TrackerCounts":
        """A copy with a list of its own (without the dataclass's keyword init: every scan takes one)."""
        out = object.__new__(TrackerCounts)
        out.__dict__.update(self.__dict__)
        out.reacquisition_times = list(self.reacquisition_times)
        return out


@dataclass
class _Tentative:
    ekf: TargetEkf
    hits: int
    scans: int


def _position_std(ekf: TargetEkf) -> float:
    """The largest standard deviation of the track's position, sqrt(max eig P_pos) (0 if NaN)."""
    position_cov = ekf.estimate.covariance[ekf.model.position_block]
    return math.sqrt(max(0.0, float(np.max(np.linalg.eigvalsh(position_cov)))))


class Tracker:
    """One UAV's target track from its own radar scans (see the module docstring)."""

    def __init__(self, ekf_factory, settings: TrackerSettings = TrackerSettings()):
        if settings.association not in ASSOCIATIONS:
            raise ValueError(f"association must be one of {ASSOCIATIONS}, not {settings.association!r}")
        self.ekf_factory = ekf_factory       # () -> a fresh TargetEkf
        self.settings = settings
        self.gamma = gate_threshold(settings.gate_probability)
        self.track: TargetEkf | None = None  # the confirmed track
        self.consecutive_misses = 0
        self.tentative: list[_Tentative] = []
        self.counts = TrackerCounts()
        self.newest_stamp = -math.inf
        self.lost_at: float | None = None
        self.last_used: tuple = ()           # detection indices that carried weight in the last update
        self._buffer: list = []              # [(scan, snapshot before it)] within the window

    # -- the estimate -------------------------------------------------------------------------
    @property
    def estimate(self) -> TargetEstimate | None:
        return None if self.track is None else self.track.estimate

    def estimate_at(self, stamp: float, tentative: bool = False) -> TargetEstimate | None:
        """The confirmed track predicted to ``stamp`` (not stored), or None.

        With ``tentative``, and no confirmed track, the best tentative one (the most hits, then
        the newest), marked ``tentative``: usable only where something else corroborates it.
        """
        ekf = self.track
        if ekf is None and tentative and self.tentative:
            ekf = max(reversed(self.tentative), key=lambda t: t.hits).ekf
        if ekf is None:
            return None
        estimate = ekf.estimate
        if stamp <= estimate.stamp:
            return TargetEstimate(estimate.stamp, estimate.mean.copy(), estimate.covariance.copy(), self.track is None)
        out = predicted(estimate, ekf.model, stamp)
        return TargetEstimate(out.stamp, out.mean, out.covariance, self.track is None)

    # -- scans --------------------------------------------------------------------------------
    def process(self, scan: Scan) -> None:
        """Take one scan, in or out of sequence."""
        if scan.stamp >= self.newest_stamp:
            self._remember(scan)
            self._apply(scan)
            self.newest_stamp = scan.stamp
            return
        if self.newest_stamp - scan.stamp > self.settings.oos_window or not self._buffer \
                or scan.stamp < self._buffer[0][0].stamp:
            self.counts.late_dropped += 1
            return
        self.counts.late_refiltered += 1
        # Restore the tracker as it was before the first buffered scan later than this one.
        position = next(i for i, (held, _) in enumerate(self._buffer) if held.stamp > scan.stamp)
        later = [held for held, _ in self._buffer[position:]]
        self._restore(self._buffer[position][1])
        del self._buffer[position:]
        for held in [scan, *later]:
            self._remember(held)
            self._apply(held)

    def _remember(self, scan: Scan) -> None:
        if self.settings.oos_window <= 0.0:
            return
        self._buffer.append((scan, self._snapshot()))
        horizon = scan.stamp - self.settings.oos_window
        while self._buffer and self._buffer[0][0].stamp < horizon:
            self._buffer.pop(0)

    def _snapshot(self):
        """What :meth:`_restore` needs to go back to this moment. The estimates are held, not
        copied (two array copies at every scan): an EKF replaces its estimate
        and never writes into it, and their arrays are made read-only here so that nothing can."""
        def ekf_state(ekf):
            estimate = ekf.estimate
            if estimate is not None:
                estimate.mean.flags.writeable = estimate.covariance.flags.writeable = False
            return estimate

        return (ekf_state(self.track) if self.track is not None else None, self.track is not None,
                self.consecutive_misses, [(ekf_state(t.ekf), t.hits, t.scans) for t in self.tentative],
                self.counts.copy(), self.lost_at)

    def _restore(self, snapshot) -> None:
        track_estimate, has_track, misses, tentative, counts, lost_at = snapshot
        late = (self.counts.late_refiltered, self.counts.late_dropped)
        self.track = None
        if has_track:
            self.track = self.ekf_factory()
            self.track.estimate = track_estimate.copy()
        self.consecutive_misses = misses
        self.tentative = []
        for estimate, hits, scans in tentative:
            ekf = self.ekf_factory()
            ekf.estimate = estimate.copy()
            self.tentative.append(_Tentative(ekf, hits, scans))
        self.counts = counts.copy()
        self.counts.late_refiltered, self.counts.late_dropped = late
        self.lost_at = lost_at

    def _apply(self, scan: Scan) -> None:
        detections = np.asarray(scan.detections, dtype=float).reshape(-1, 2)
        position = np.asarray(scan.uav_position, dtype=float)
        unused = list(range(len(detections)))
        self.last_used = ()
        if self.track is not None:
            unused = self._update_confirmed(scan.stamp, detections, position)
            if self.last_used and scan.labels is not None and not scan.labels[self.last_used[0]]:
                self.counts.false_used += 1
        if self.track is None:
            self._manage_tentative(scan.stamp, detections, unused, position)

    def _gate(self, ekf: TargetEkf, stamp, detections, indices, position):
        """(gated indices, their innovations, d^2, H, S) for ``ekf`` predicted to ``stamp``."""
        ekf.predict(stamp)
        model, estimate = ekf.model, ekf.estimate
        if _compiled_gate is not None:
            try:
                # ``indices``: ascending and distinct (all of them, or those no track took), so as
                # many as the detections is all of them, and their rows are the detections.
                rows = _NO_DETECTIONS if not indices else (
                    detections if len(indices) == len(detections) else detections[indices])
                jacobian, s, innovations, distances = _compiled_gate(
                    estimate.mean, estimate.covariance, model.position_index[0], model.position_index[1],
                    position, rows, ekf.noise.covariance)
            except np.linalg.LinAlgError:
                raise
            except NOT_COMPILED:
                pass
            else:
                if not indices:
                    return [], np.empty((0, 2)), np.empty(0), jacobian, s
                keep = [k for k, d in enumerate(distances.tolist()) if d <= self.gamma]
                if len(keep) == len(indices):        # every one gated in: the arrays as they are
                    return list(indices), innovations, distances, jacobian, s
                return ([indices[k] for k in keep], innovations[keep], distances[keep], jacobian, s)
        index = model.position_selector
        target = estimate.mean[index]
        jacobian = np.zeros((2, model.dim))
        jacobian[:, index] = measurement_jacobian(target, position)
        s = innovation_covariance(estimate.covariance, jacobian, ekf.noise.covariance)
        if not indices:
            return [], np.empty((0, 2)), np.empty(0), jacobian, s
        innovations = wrapped_innovations(detections[indices], measure(target, position))
        distances = mahalanobis_squared(innovations, s)
        keep = [k for k, d in enumerate(distances) if d <= self.gamma]
        return ([indices[k] for k in keep], innovations[keep], distances[keep], jacobian, s)

    def _update_confirmed(self, stamp, detections, position) -> list[int]:
        track, settings = self.track, self.settings
        everything = list(range(len(detections)))
        gated = None            # nearest neighbour (a lone detection without clutter too): one call
        if settings.association == "nearest" or len(detections) <= 1 and settings.clutter_density == 0.0:
            gated = self._nearest_update_compiled(track, stamp, detections, position)
        if gated is None:
            gated = self._gate_and_update(track, stamp, detections, everything, position)
        self.counts.gated += len(detections) - len(gated)
        if gated:
            self.consecutive_misses = 0
            self.counts.updates += 1
        else:
            self.consecutive_misses += 1
            self.counts.misses += 1
        if self.consecutive_misses >= settings.max_misses or (
                settings.max_position_std != math.inf            # (never exceeded: no eigenvalues needed)
                and not _position_std(track) <= settings.max_position_std):
            self.track = None
            self.consecutive_misses = 0
            self.counts.track_losses += 1
            self.lost_at = stamp
        # Detections outside the gate may start tentative tracks (only if the track is lost).
        return [i for i in everything if i not in gated]

    def _gate_and_update(self, track, stamp, detections, everything, position) -> list[int]:
        """Predict, gate and update the confirmed track (nearest neighbour or PDA): the gated indices."""
        settings = self.settings
        gated, innovations, distances, jacobian, s = self._gate(track, stamp, detections, everything, position)
        estimate = track.estimate
        if not gated:
            return gated
        if settings.association == "nearest" or len(gated) == 1 and settings.clutter_density == 0.0:
            best = int(distances.argmin())
            # The EKF's own update on that detection: bit-identical to the ideal-radar filter.
            track.update(detections[gated[best]], position)
            self.last_used = (gated[best],)
        else:
            beta_0, betas = pda_weights(distances, s, settings.detection_probability,
                                        settings.gate_probability, settings.clutter_density)
            mean, cov = pda_update(estimate.mean, estimate.covariance, innovations, jacobian,
                                   track.noise.covariance, beta_0, betas)
            track.estimate = TargetEstimate(estimate.stamp, mean, cov)
            self.last_used = tuple(gated[k] for k in np.argsort(-betas, kind="stable") if betas[k] > 0)
        return gated

    def _nearest_update_compiled(self, track: TargetEkf, stamp, detections, position) -> list[int] | None:
        """:meth:`_gate_and_update` with nearest-neighbour association in one compiled call (its
        numbers: test_compiled_estimation.py): the gated indices; None, nothing changed, where that
        call does not run (not built, or an input it refuses: the three calls then run or raise)."""
        if _compiled_nearest_update is None:
            return None
        estimate, model, dt = track.estimate, track.model, stamp - track.estimate.stamp
        predicting = dt > 0.0                    # TargetEkf.predict's condition
        try:
            mean, cov, distances, best = _compiled_nearest_update(
                estimate.mean, estimate.covariance, model.transition(dt) if predicting else None,
                model.process_noise(dt) if predicting else None, *track._position_index, position, detections,
                track.noise.covariance, self.gamma)
        except (np.linalg.LinAlgError, *NOT_COMPILED):
            return None
        if best >= 0 or predicting:              # a prediction keeps ``tentative``, an update drops it
            track.estimate = TargetEstimate(stamp if predicting else estimate.stamp, mean, cov,
                                            estimate.tentative and best < 0)
        if best < 0:
            return []
        self.last_used = (best,)
        return [0] if len(detections) == 1 else [k for k, d in enumerate(distances.tolist()) if d <= self.gamma]

    def _manage_tentative(self, stamp, detections, unused, position) -> None:
        settings = self.settings
        survivors = []
        for tentative in self.tentative:
            gated, _, distances, _, _ = self._gate(tentative.ekf, stamp, detections, unused, position)
            tentative.scans += 1
            if gated:
                best = gated[int(distances.argmin())]
                tentative.ekf.update(detections[best], position)
                tentative.hits += 1
                unused = [i for i in unused if i != best]
            if tentative.hits >= settings.confirm_hits and self.track is None:
                self._confirm(tentative, stamp)
                continue
            if tentative.scans < settings.confirm_window:
                survivors.append(tentative)
        if self.track is not None:
            self.tentative = []
            return
        for i in unused:
            ekf = self.ekf_factory()
            ekf.initialise(stamp, detections[i], position)
            survivors.append(_Tentative(ekf, 1, 1))
        if settings.confirm_hits <= 1 and self.track is None:
            first = next((t for t in survivors if t.hits >= 1), None)
            if first is not None:
                self._confirm(first, stamp)
                survivors = []
        self.tentative = survivors[-settings.max_tentative:] if self.track is None else []

    def _confirm(self, tentative: _Tentative, stamp) -> None:
        self.track = tentative.ekf
        self.consecutive_misses = 0
        self.counts.confirmations += 1
        if self.lost_at is not None:
            self.counts.reacquisition_times.append(stamp - self.lost_at)
            self.lost_at = None
