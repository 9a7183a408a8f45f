"""The separation layer: no method's sequence may bring two UAVs closer than a bound.

The paper's UAVs share one altitude and avoid nothing. Every chosen sequence (the MPC with
either objective, LVFG, the direction fallback, idle) passes through :meth:`SeparationLayer.choose`
before it is applied and published:

1. Own path: the sequence, held at its last command up to ``look_ahead`` seconds, rolled out
   with the airframe model of eq. (1) (lags and all: a fixed-wing cannot stop), so whether a
   conflict can still be avoided is decided with the turn-rate and speed limits of eqs. (2)-(3).
2. Each neighbour's path: from its newest state and sequence, extrapolated as the planner does
   (:meth:`~.agent.UavAgent._extrapolated`), with a required distance of ``min_separation`` plus
   ``age_margin_rate`` times the age of that state (link loss, delay).
3. The closest approach of the two paths is computed on every segment between steps (linear
   in between), not only at the steps, so a fast crossing cannot slip between two samples.
4. If the planner's sequence keeps every required distance it is used unchanged. Otherwise the
   layer picks, among the candidates (the planner's sequence and constant commands over a grid
   of the command box: speeds v_c - dv, v_c, v_c + dv and turn rates -w, -w/2, 0, w/2, w), the
   feasible one closest to the planner's first command (normalised by the box), with the rule of
   the road: a candidate turning further left than the planner's choice costs more than any
   other, so two UAVs resolving one conflict both turn right (clockwise) and diverge instead of
   dodging into each other. If none is feasible (already below the bound, or a conflict that
   can no longer be avoided), it takes the candidate that maximises the worst margin, then the
   distance at the end of the look-ahead: it steers to increase the separation.

Why this cannot deadlock: there is no waiting; every UAV always flies a command from the box.
Two UAVs in conflict both turn right of their plans, which rotates their relative velocity in one
sense; their closest approach then grows until the planner's own choice is feasible again, and
the layer hands control back. Three or more UAVs turn right about their common conflict point,
like traffic around a roundabout.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from . import compiled
from .compiled import all_finite
from .kinematics import UavLimits


@dataclass(frozen=True)
class SafetySettings:
    """The scenario's ``safety.*`` keys."""

    enabled: bool = True
    min_separation: float = 100.0          # m
    look_ahead: float = 5.0                # s: how far ahead conflicts are checked
    age_margin_rate: float = 25.0          # m of margin per s of age of a neighbour's state
    max_age: float = 10.0                  # s: a neighbour heard of longer ago is not avoided
    left_turn_penalty: float = 4.0         # the rule of the road's weight (see the module doc)


def closest_approach(own_paths: np.ndarray, other_path: np.ndarray) -> np.ndarray:
    """Minimum distance between paths sampled at the same times, linear between samples.

    ``own_paths`` (C, T+1, 2) for C candidates, ``other_path`` (T+1, 2); returns (C,).
    On each segment the relative position is r(s) = r0 + s (r1 - r0), s in [0, 1]; its minimum
    norm is at s* = clip(-r0 . d / |d|^2, 0, 1). In C when the compiled kernel is built (the same
    operations in the same order: the tests compare the two bit for bit).
    """
    if compiled.closest_approach_kernel is not None:
        return compiled.closest_approach_kernel(np.asarray(own_paths, dtype=float), np.asarray(other_path, dtype=float))
    return closest_approach_numpy(own_paths, other_path)


def closest_approach_numpy(own_paths: np.ndarray, other_path: np.ndarray) -> np.ndarray:
    """:func:`closest_approach` in numpy (where the compiled kernel is not built; the tests' reference)."""
    relative = own_paths - other_path[None, :, :]
    start, end = relative[:, :-1, :], relative[:, 1:, :]
    direction = end - start
    length2 = np.einsum("ctk,ctk->ct", direction, direction)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(length2 > 0.0, -np.einsum("ctk,ctk->ct", start, direction) / length2, 0.0)
    s = np.clip(s, 0.0, 1.0)
    nearest = start + s[..., None] * direction
    with np.errstate(over="ignore", invalid="ignore"):
        distance = np.sqrt(np.min(np.einsum("ctk,ctk->ct", nearest, nearest), axis=1))
    return np.nan_to_num(distance, nan=0.0)       # absurd (overflowing) paths count as a collision


def rollout_positions(state: np.ndarray, sequences: np.ndarray, limits: UavLimits,
                      time_step: float) -> np.ndarray:
    """Positions (C, T+1, 2) of C command sequences (C, T, 2) from one state, eq. (1), batched;
    in C when the compiled kernel is built (the same operations in the same order: the tests
    compare the two bit for bit)."""
    speed_gain = time_step / limits.speed_time_constant
    turn_gain = time_step / limits.turn_rate_time_constant
    if compiled.rollout_positions_kernel is not None:
        return compiled.rollout_positions_kernel(np.asarray(state, dtype=float), np.asarray(sequences, dtype=float),
                                                 float(time_step), speed_gain, turn_gain)
    return rollout_positions_numpy(state, sequences, speed_gain, turn_gain, time_step)


def rollout_positions_numpy(state, sequences, speed_gain: float, turn_gain: float, time_step: float) -> np.ndarray:
    """:func:`rollout_positions` in numpy (where the compiled kernel is not built; the tests' reference)."""
    count, steps, _ = sequences.shape
    x = np.full(count, float(state[0]))
    y = np.full(count, float(state[1]))
    heading = np.full(count, float(state[2]))
    speed = np.full(count, float(state[3]))
    turn = np.full(count, float(state[4]))
    out = np.empty((count, steps + 1, 2))
    out[:, 0, 0], out[:, 0, 1] = x, y
    for k in range(steps):
        x, y, heading, speed, turn = (x + time_step * speed * np.cos(heading),
                                      y + time_step * speed * np.sin(heading),
                                      heading + time_step * turn,
                                      speed + speed_gain * (sequences[:, k, 0] - speed),
                                      turn + turn_gain * (sequences[:, k, 1] - turn))
        out[:, k + 1, 0], out[:, k + 1, 1] = x, y
    return out


@dataclass
class SafetyOutcome:
    sequence: np.ndarray          # (N, 2), within the box
    changed: bool                 # the layer replaced the planner's sequence
    predicted_closest: float      # m: the chosen sequence's predicted closest approach (inf: none near)


class SeparationLayer:
    """One UAV's separation check and replacement (see the module docstring)."""

    def __init__(self, limits: UavLimits, settings: SafetySettings, time_step: float, horizon: int):
        self.limits = limits
        self.settings = settings
        self.time_step = time_step
        self.horizon = horizon
        self.steps = max(horizon, int(math.ceil(settings.look_ahead / time_step - 1e-9)))
        fractions = np.array([0.0, -0.25, 0.25, -0.5, 0.5, -1.0, 1.0, -2.0, 2.0])
        self.offsets = np.array([(limits.max_speed_change * dv, limits.max_turn_rate * dw)
                                 for dw in fractions for dv in fractions])        # (81, 2)
        self.fastest = limits.cruise_speed + limits.max_speed_change
        self._held_rows: dict[int, np.ndarray] = {}     # sequence length -> steps_for's row of each step

    def steps_for(self, sequence: np.ndarray) -> np.ndarray:
        """A sequence held at its last command up to the look-ahead."""
        index = self._held_rows.get(len(sequence))          # (a decision or two per step: built once)
        if index is None:
            index = self._held_rows[len(sequence)] = np.minimum(np.arange(self.steps), len(sequence) - 1)
            index.flags.writeable = False
        return sequence[index]

    def required(self, age: float) -> float:
        """The distance to keep from a neighbour whose state is ``age`` s old."""
        return self.settings.min_separation + self.settings.age_margin_rate * max(0.0, age)

    def may_conflict(self, own_position, their_position, their_fastest: float, age: float) -> bool:
        """Whether two UAVs this far apart could come within the required distance over the
        look-ahead (both at full speed toward each other, the neighbour also over the age of its
        position); if not, no path need be rolled out."""
        gap = compiled.hypot(float(their_position[0]) - float(own_position[0]),
                             float(their_position[1]) - float(own_position[1]))
        travel = (self.fastest + their_fastest + 2.0) * self.steps * self.time_step + their_fastest * max(0.0, age)
        return gap <= self.required(age) + travel

    def may_conflict_each(self, own_position, states, their_fastest, ages) -> list[bool]:
        """:meth:`may_conflict` of each neighbour (its state, fastest speed, age), in one compiled
        call where it is built."""
        if compiled.may_conflict_kernel is not None:
            try:
                return compiled.may_conflict_kernel(
                    float(own_position[0]), float(own_position[1]), states, their_fastest, ages, self.fastest,
                    self.steps, self.time_step, self.settings.min_separation, self.settings.age_margin_rate)
            except compiled.NOT_COMPILED:
                pass
        return [self.may_conflict(own_position, state, fastest, age)
                for state, fastest, age in zip(states, their_fastest, ages)]

    def choose(self, own_state, planned: np.ndarray, neighbours) -> SafetyOutcome:
        """``neighbours``: [(path (steps+1, 2) from now, neighbour's fastest speed, age in s)]."""
        near = []
        for path, their_fastest, age in neighbours:
            if all_finite(path) and self.may_conflict(own_state, path[0], their_fastest, age):
                near.append((path, self.required(age)))
        if not near:
            return SafetyOutcome(planned, False, math.inf)
        # The planner's own sequence first: in the common case it is feasible and nothing else
        # is rolled out.
        planned_path = rollout_positions(np.asarray(own_state, dtype=float), self.steps_for(planned)[None],
                                         self.limits, self.time_step)[0]
        # Against every near neighbour at once (the same elementwise arithmetic as one at a time;
        # closest_approach is symmetric in its two paths).
        approaches = closest_approach(np.array([path for path, _ in near]), planned_path)
        if all(approach >= required for approach, (_, required) in zip(approaches.tolist(), near)):
            return SafetyOutcome(planned, False, float(approaches.min()))
        # Candidates: the planner's sequence shifted by offsets over the whole box (clipped to
        # it), the unshifted one first; an offset of 2 reaches either edge from anywhere.
        candidates = self.limits.clip(self.steps_for(planned)[None, :, :] + self.offsets[:, None, :])
        paths = rollout_positions(np.asarray(own_state, dtype=float), candidates, self.limits,
                                  self.time_step)
        worst = np.full(len(candidates), np.inf)
        closest = np.full(len(candidates), np.inf)
        end_distance = np.full(len(candidates), np.inf)
        for path, required in near:
            approach = closest_approach(paths, path)
            worst = np.minimum(worst, approach - required)
            closest = np.minimum(closest, approach)
            with np.errstate(over="ignore", invalid="ignore"):
                end_distance = np.minimum(end_distance, np.nan_to_num(
                    np.hypot(*(paths[:, -1, :] - path[-1]).T), nan=0.0))
        feasible = np.flatnonzero(worst >= 0.0)
        if len(feasible):
            change = candidates[:, :self.horizon, :] - planned[None, :, :]
            deviation = (np.mean((change[:, :, 0] / max(self.limits.max_speed_change, 1e-9)) ** 2, axis=1)
                         + np.mean((change[:, :, 1] / self.limits.max_turn_rate) ** 2, axis=1))
            deviation += self.settings.left_turn_penalty * (self.offsets[:, 1] > 0.0)
            best = int(feasible[np.argmin(deviation[feasible])])      # ties: the lowest index
        else:
            top = np.max(worst)
            tied = np.flatnonzero(worst >= top - 1e-6)
            best = int(tied[np.argmax(end_distance[tied])])
        if best == 0:
            return SafetyOutcome(planned, False, float(closest[0]))
        return SafetyOutcome(candidates[best, :self.horizon, :].copy(), True, float(closest[best]))
