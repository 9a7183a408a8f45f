"""Target motion models for the EKF and the target simulator.

The state is stacked per axis: constant velocity ``[x, vx, y, vy]``; Singer ``[x, vx, ax, y, vy, ay]``
(the order of the paper's initial covariance diag(1e5, 1e3, 10, 1e5, 1e3, 10), section 5.3).
Both are linear, so one :class:`LinearMotionModel` interface serves prediction and extrapolation.
"""
from __future__ import annotations

from dataclasses import dataclass
import functools
import math

import numpy as np

from .compiled import NOT_COMPILED, estimation as _compiled


class LinearMotionModel:
    """x_{k+1} = F(dt) x_k + w, w ~ N(0, Q(dt)), identical and independent on the two axes."""

    axis_size: int = 2
    name: str = "model"

    @property
    def dim(self) -> int:
        return 2 * self.axis_size

    @property
    def position_index(self) -> tuple[int, int]:
        return (0, self.axis_size)

    @property
    def velocity_index(self) -> tuple[int, int]:
        return (1, self.axis_size + 1)

    def axis_transition(self, dt: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def axis_process_noise(self, dt: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def transition(self, dt: float) -> np.ndarray:
        """F(dt) for the full state (block diagonal over the axes); read-only, computed once per dt."""
        return _cached_block(self, "axis_transition", dt)

    def process_noise(self, dt: float) -> np.ndarray:
        """Q(dt) for the full state (block diagonal over the axes); read-only, computed once per dt."""
        return _cached_block(self, "axis_process_noise", dt)

    @property
    def position_selector(self) -> np.ndarray:
        """``position_index`` as an index array (read-only), for ``mean[...]``."""
        return index_selectors(self.position_index)[0]

    @property
    def velocity_selector(self) -> np.ndarray:
        """``velocity_index`` as an index array (read-only)."""
        return index_selectors(self.velocity_index)[0]

    @property
    def position_block(self) -> tuple:
        """The ``np.ix_`` of ``position_index``: ``covariance[model.position_block]`` is the 2x2
        position covariance."""
        return index_selectors(self.position_index)[1]

    @property
    def position_entries(self):
        """What picks the position entries [x, y] of a state in that order, as cheaply as numpy
        can (:func:`pair_entries`): ``mean[model.position_entries]``."""
        return pair_entries(self.position_index)

    @property
    def velocity_entries(self):
        """What picks the velocity entries [vx, vy] of a state (:func:`pair_entries`)."""
        return pair_entries(self.velocity_index)

    @property
    def position_block_entries(self) -> tuple:
        """What picks the 2x2 position covariance: ``covariance[model.position_block_entries]``,
        a view through two basic slices where :attr:`position_entries` is one, else
        :attr:`position_block`."""
        entries = self.position_entries
        return (entries, entries) if isinstance(entries, slice) else self.position_block

    def extrapolate_positions(self, state: np.ndarray, dt: float, steps: int) -> np.ndarray:
        """Mean positions at t, t+dt, ..., t+steps*dt (shape ``(steps+1, 2)``): Step 3 of Algorithm 1."""
        transition = self.transition(dt)
        current = np.asarray(state, dtype=float)
        if _compiled is not None:
            try:
                return _compiled.extrapolate(current, transition, self.position_index[0],
                                             self.position_index[1], steps)
            except NOT_COMPILED:
                pass
        out = np.empty((steps + 1, 2))
        index = self.position_selector
        out[0] = current[index]
        for row in range(1, steps + 1):
            current = transition @ current
            out[row] = current[index]
        return out

    def state_from_position_velocity(self, position, velocity) -> np.ndarray:
        """A state with the given position and velocity and zero acceleration."""
        state = np.zeros(self.dim)
        state[list(self.position_index)] = position
        state[list(self.velocity_index)] = velocity
        return state


@functools.lru_cache(maxsize=256)
def _cached_block(model: LinearMotionModel, axis_matrix: str, dt: float) -> np.ndarray:
    """The block-diagonal full-state matrix of ``model.<axis_matrix>(dt)``, cached: a mission
    asks for the same few dt (the time step, the radar's scan offsets) thousands of times.
    The models are frozen dataclasses, so (model, dt) determines the matrix."""
    out = _block2(getattr(model, axis_matrix)(dt))
    out.flags.writeable = False
    return out


def pair_entries(index: tuple[int, int]):
    """What picks entries ``index`` = (i, j) of a vector in that order: the basic slice where
    0 <= i < j (a view, no copy on every read), else the index array (a copy)."""
    first, second = index
    return slice(first, second + 1, second - first) if 0 <= first < second else np.array(index)


@functools.lru_cache(maxsize=16)
def index_selectors(index: tuple) -> tuple:
    """(the index array, the np.ix_ block) of a tuple of state indices, built once (read-only)."""
    selector = np.array(index)
    selector.flags.writeable = False
    return selector, np.ix_(index, index)


def _block2(block: np.ndarray) -> np.ndarray:
    size = block.shape[0]
    out = np.zeros((2 * size, 2 * size))
    out[:size, :size] = block
    out[size:, size:] = block
    return out


@dataclass(frozen=True)
class ConstantVelocity(LinearMotionModel):
    """Nearly constant velocity: white acceleration of power spectral density ``noise_density`` (m^2/s^3)."""

    noise_density: float = 0.01
    axis_size: int = 2
    name: str = "constant_velocity"

    def axis_transition(self, dt: float) -> np.ndarray:
        return np.array([[1.0, dt], [0.0, 1.0]])

    def axis_process_noise(self, dt: float) -> np.ndarray:
        q = self.noise_density
        return q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])


@dataclass(frozen=True)
class Singer(LinearMotionModel):
    """Singer (1970) maneuvering model: acceleration is a first-order Markov process.

    ``maneuver_time_constant`` is tau_m (s), alpha = 1/tau_m; ``acceleration_variance`` is
    sigma_m^2 (m^2/s^4). F and Q are the closed forms of Singer (1970), also in Bar-Shalom,
    Li and Kirubarajan (2001), section 8.2.
    """

    maneuver_time_constant: float = 20.0
    acceleration_variance: float = 1.0
    axis_size: int = 3
    name: str = "singer"

    def axis_transition(self, dt: float) -> np.ndarray:
        alpha = 1.0 / self.maneuver_time_constant
        decay = math.exp(-alpha * dt)
        return np.array([
            [1.0, dt, (alpha * dt - 1.0 + decay) / alpha ** 2],
            [0.0, 1.0, (1.0 - decay) / alpha],
            [0.0, 0.0, decay],
        ])

    def axis_process_noise(self, dt: float) -> np.ndarray:
        a = 1.0 / self.maneuver_time_constant
        e1 = math.exp(-a * dt)
        e2 = math.exp(-2.0 * a * dt)
        adt = a * dt
        q11 = (1.0 - e2 + 2.0 * adt + 2.0 * adt ** 3 / 3.0 - 2.0 * adt ** 2 - 4.0 * adt * e1) / (2.0 * a ** 5)
        q12 = (e2 + 1.0 - 2.0 * e1 + 2.0 * adt * e1 - 2.0 * adt + adt ** 2) / (2.0 * a ** 4)
        q13 = (1.0 - e2 - 2.0 * adt * e1) / (2.0 * a ** 3)
        q22 = (4.0 * e1 - 3.0 - e2 + 2.0 * adt) / (2.0 * a ** 3)
        q23 = (e2 + 1.0 - 2.0 * e1) / (2.0 * a ** 2)
        q33 = (1.0 - e2) / (2.0 * a)
        scale = 2.0 * a * self.acceleration_variance
        return scale * np.array([[q11, q12, q13], [q12, q22, q23], [q13, q23, q33]])


def make_motion_model(name: str, **parameters) -> LinearMotionModel:
    """Build a motion model by its configuration name."""
    if name == "constant_velocity":
        return ConstantVelocity(noise_density=parameters.get("noise_density", 0.01))
    if name == "singer":
        return Singer(maneuver_time_constant=parameters["maneuver_time_constant"],
                      acceleration_variance=parameters["acceleration_variance"])
    raise ValueError(f"unknown motion model {name!r} (constant_velocity or singer)")
