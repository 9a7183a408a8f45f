"""Faults on the inter-UAV links, with the same meaning in the simulator and the ROS system.

A message of kind ``state``, ``estimate`` or ``sequence`` sent by UAV j at step s reaches UAV i at
step s + d (d = ``link_delay_steps``; a control sequence is used one step after it is sent, as
without faults), unless it is dropped: during the burst outage [outage_start, outage_end), or
with probability ``link_drop_probability``, decided by a draw that depends only on (scenario
seed, receiver, sender, kind, step) so that both runners drop the same messages whatever the
order in which they handle them. A lost UAV sends nothing from its loss time on.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .agent import NeighbourReport

KINDS = ("state", "estimate", "sequence")
FAULT_STREAM = 7_000_001        # keeps fault draws apart from the radar and target streams


@dataclass(frozen=True)
class FaultSettings:
    link_drop_probability: float = 0.0
    link_delay_steps: int = 0
    outage_start: float | None = None      # s
    outage_end: float | None = None        # s
    lost_uavs: tuple[int, ...] = ()
    loss_times: tuple[float, ...] = ()     # s, one per lost UAV

    @property
    def active(self) -> bool:
        return (self.link_drop_probability > 0.0 or self.link_delay_steps > 0
                or self.outage_start is not None or bool(self.lost_uavs))

    def loss_time(self, uav_id: int) -> float | None:
        for lost, when in zip(self.lost_uavs, self.loss_times):
            if lost == uav_id:
                return when
        return None


class LinkModel:
    """Which inter-UAV messages arrive, and when (deterministic)."""

    def __init__(self, settings: FaultSettings, seed: int, time_step: float):
        self.settings = settings
        self.seed = int(seed)
        self.time_step = time_step

    def alive(self, uav_id: int, step: int) -> bool:
        """False from the first step at or after the UAV's loss time."""
        when = self.settings.loss_time(uav_id)
        return when is None or step * self.time_step < when - 1e-9

    def loss_step(self, uav_id: int) -> int | None:
        when = self.settings.loss_time(uav_id)
        return None if when is None else int(math.ceil(when / self.time_step - 1e-9))

    def dropped(self, sender: int, receiver: int, kind: str, sent_step: int) -> bool:
        settings = self.settings
        t = sent_step * self.time_step
        if (settings.outage_start is not None and settings.outage_end is not None
                and settings.outage_start <= t < settings.outage_end):
            return True
        if settings.link_drop_probability <= 0.0:
            return False
        draw = np.random.default_rng([self.seed, FAULT_STREAM, receiver, sender, KINDS.index(kind),
                                      sent_step]).random()
        return bool(draw < settings.link_drop_probability)

    def usable_step(self, kind: str, sent_step: int) -> int:
        """The step at which a message sent at ``sent_step`` is first used by its receiver."""
        return sent_step + self.settings.link_delay_steps + (1 if kind == "sequence" else 0)

    def latest_usable(self, kind: str, step: int) -> int:
        """The newest sent step whose message could be in use at ``step`` (may be negative)."""
        return step - self.settings.link_delay_steps - (1 if kind == "sequence" else 0)

    def newest_expected(self, sender: int, receiver: int, kind: str, step: int, not_before: int = 0):
        """The newest sent step whose message UAV ``receiver`` holds at ``step`` (or None).

        Scans back from the newest usable step to ``not_before``: :class:`Holdings` keeps what it
        has scanned, so a mission costs one draw per message, not one per message and step.
        """
        latest = self.latest_usable(kind, step)
        if not self.settings.active:             # no loss, outage or drop: the newest usable step
            return latest if latest >= not_before else None
        for sent in range(latest, not_before - 1, -1):
            if not self.alive(sender, sent):
                continue
            if not self.dropped(sender, receiver, kind, sent):
                return sent
        return None


class Holdings:
    """What one UAV holds of each neighbour under the link model: kind -> (sent step, payload).

    Both runners use it: the simulator hands it the messages its senders produced, the ROS node
    the messages it received; :meth:`due` says which message each step should bring, so a node
    waits for exactly those and the two runners feed the agent the same reports.
    """

    def __init__(self, link: LinkModel, receiver: int, senders):
        self.link = link
        self.receiver = receiver
        self.held = {j: {kind: None for kind in KINDS} for j in senders}
        # (sender, kind) -> (newest sent step examined, newest of those that gets through or None):
        # every sent step is decided once, so a mission is linear in its length even when every
        # message is dropped (before, each step scanned back to step 0: quadratic)
        self._scanned = {(j, kind): (-1, None) for j in senders for kind in KINDS}

    def due(self, step: int) -> dict:
        """{(sender, kind): sent step} of the newer messages that reach this UAV at ``step``.

        The newest message that gets through among those sent up to the newest usable step, if
        it is newer than the one held (the same answer as scanning back from that step to the
        held one + 1, which :meth:`LinkModel.newest_expected` does).
        """
        out = {}
        link = self.link
        if not link.settings.active:        # every message arrives, at once: the newest usable one
            latest = {kind: link.latest_usable(kind, step) for kind in KINDS}    # the same for every sender
            for sender, kinds in self.held.items():
                for kind, current in kinds.items():
                    newest = latest[kind]
                    if newest >= 0 and (current is None or newest > current[0]):
                        out[(sender, kind)] = newest
            return out
        for sender, kinds in self.held.items():
            for kind, current in kinds.items():
                key = (sender, kind)
                latest = link.latest_usable(kind, step)
                scanned, newest = self._scanned[key]
                if latest > scanned:
                    found = link.newest_expected(sender, self.receiver, kind, step, not_before=scanned + 1)
                    if found is not None:
                        newest = found
                    self._scanned[key] = (latest, newest)
                elif latest < scanned:                      # asked about an earlier step: no cache
                    newest = link.newest_expected(sender, self.receiver, kind, step,
                                                  not_before=0 if current is None else current[0] + 1)
                if newest is not None and (current is None or newest > current[0]):
                    out[key] = newest
        return out

    def take(self, sender: int, kind: str, sent_step: int, payload) -> None:
        self.held[sender][kind] = (sent_step, payload)

    def reports(self, stamp_of) -> list:
        """NeighbourReports of what is held; ``stamp_of(step)`` gives a step's time (s).

        Payloads: a state array, a TargetEstimate (or None), a (sequence, direction, claim time).
        """
        out = []
        for sender, kinds in self.held.items():
            state, estimate, sequence = kinds["state"], kinds["estimate"], kinds["sequence"]    # KINDS
            out.append(NeighbourReport(
                sender, None if state is None else state[1], None if estimate is None else estimate[1],
                None if sequence is None else sequence[1][0], 0 if sequence is None else sequence[1][1],
                None if sequence is None else sequence[1][2],
                state_stamp=None if state is None else stamp_of(state[0]),
                sequence_stamp=None if sequence is None else stamp_of(sequence[0])))
        return out
