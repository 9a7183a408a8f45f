"""Target truth generators: a motion model driven by its own seeded noise stream."""
from __future__ import annotations

import numpy as np

from ..core.motion_models import ConstantVelocity, LinearMotionModel

TARGET_STREAM = 0   # UAV ids start at 1, so stream (seed, 0) belongs to the target


class ModelTarget:
    """Truth from a linear motion model; a constant-velocity truth moves without noise."""

    def __init__(self, model: LinearMotionModel, initial_state: np.ndarray, time_step: float, seed: int):
        self.model = model
        self.state = np.asarray(initial_state, dtype=float).copy()
        self.time_step = time_step
        self._transition = model.transition(time_step)
        self._noisy = not isinstance(model, ConstantVelocity)
        if self._noisy:
            self._noise_factor = np.linalg.cholesky(model.process_noise(time_step)
                                                    + 1e-15 * np.eye(model.dim))
        self._rng = np.random.default_rng([int(seed), TARGET_STREAM])

    @property
    def position(self) -> np.ndarray:
        return self.state[list(self.model.position_index)]

    @property
    def velocity(self) -> np.ndarray:
        return self.state[list(self.model.velocity_index)]

    def advance(self) -> None:
        self.state = self._transition @ self.state
        if self._noisy:
            self.state = self.state + self._noise_factor @ self._rng.standard_normal(self.model.dim)


def make_target(scenario):
    """The scenario's target truth: a motion model, or a recorded trajectory."""
    if scenario.target_trajectory is not None:
        from .trajectory import RecordedTarget

        path, first_fix, last_fix = scenario.target_trajectory
        return RecordedTarget.from_plt(path, scenario.time_step, first_fix, last_fix)
    return ModelTarget(scenario.target_model, scenario.target_initial_state, scenario.time_step,
                       scenario.seed)
