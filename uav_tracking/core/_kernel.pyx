# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=False, infer_types=False
"""The planner's compiled kernel (Cython, built ahead of time by setup.py; imported through
:mod:`uav_tracking.core.compiled`).

It runs the same Algorithm 1 as :meth:`~uav_tracking.core.planner.ObservationPlanner.solve`:
the same closed-form 2x2 FIM terms (eqs. 7-9, 24, 27), the costate recursion (eqs. 19-23, 29),
the sign switch (31)-(33), the normalised step (34) and the step halving of section 4.2, one
candidate at a time. Only the order of floating-point sums differs from the numpy version, which
stays the reference: the tests require the same iterations and the same objective to 1e-9 on
captured instances.

Floating point: every expression keeps the operation order of the numba kernel this replaced,
so the numbers are the same to the bit; setup.py compiles it without fast-math and without FMA
contraction, with libm's cos, sin and hypot. ``cdivision=False``: a zero divisor (a UAV exactly
on the target's predicted position) raises ZeroDivisionError, as numba's default error model did.
The work buffers are allocated once per solve; the inner functions allocate nothing.
"""
cimport cython
from libc.math cimport atan2, cos, sin, hypot, fabs, sqrt, isfinite, INFINITY
from libc.float cimport DBL_MAX
from libc.stdlib cimport malloc, free
from libc.string cimport memcpy

import numpy as np


cdef struct Work:
    # One solve's buffers (horizon + 1 each): the rollout and the per-step position gradients.
    double *xs
    double *ys
    double *headings
    double *speeds
    double *gx
    double *gy


cdef Work _allocate(Py_ssize_t steps, double **block) except *:
    cdef Work work
    block[0] = <double *> malloc(6 * steps * sizeof(double))
    if block[0] == NULL:
        raise MemoryError()
    work.xs = block[0]
    work.ys = block[0] + steps
    work.headings = block[0] + 2 * steps
    work.speeds = block[0] + 3 * steps
    work.gx = block[0] + 4 * steps
    work.gy = block[0] + 5 * steps
    return work


cdef inline bint _keeps_apart(double candidate_closest, double current_closest,
                              double min_separation) noexcept:
    """The separation rule of the standoff-geometry option (planner.keeps_apart's C copy): a step
    may not bring the closest approach below ``min_separation``, nor lower it further once below."""
    return (candidate_closest >= min_separation) | (candidate_closest >= current_closest)


cdef inline void _rollout(const double *state, const double *sequence, Py_ssize_t horizon, double ts,
                          double speed_gain, double turn_gain, Work work) noexcept:
    """Positions, headings and speeds over the horizon under eq. (1); ``sequence`` is (horizon, 2)."""
    cdef double x = state[0], y = state[1], heading = state[2], speed = state[3], turn = state[4]
    cdef double nx, ny
    cdef Py_ssize_t l
    for l in range(horizon + 1):
        work.xs[l] = x
        work.ys[l] = y
        work.headings[l] = heading
        work.speeds[l] = speed
        if l < horizon:
            nx = x + ts * speed * cos(heading)
            ny = y + ts * speed * sin(heading)
            heading = heading + ts * turn
            speed = speed + speed_gain * (sequence[2 * l] - speed)
            turn = turn + turn_gain * (sequence[2 * l + 1] - turn)
            x = nx
            y = ny


cdef inline double _closest(Work work, Py_ssize_t steps, const double[:, :, :] neighbours) noexcept:
    """Smallest distance over the horizon to a neighbour's predicted position (inf without any)."""
    cdef double closest = INFINITY, distance
    cdef Py_ssize_t j, l
    for j in range(neighbours.shape[0]):
        for l in range(steps):
            distance = hypot(work.xs[l] - neighbours[j, l, 0], work.ys[l] - neighbours[j, l, 1])
            if distance < closest:              # min(closest, distance), as Python and numba take it
                closest = distance
    return closest


cdef double _evaluate(const double *state, const double *sequence, Py_ssize_t horizon,
                      const double[:, :] targets, const double[:] others_c, const double[:] others_x,
                      const double[:] others_y, double a, double b, double rd2, double ts, double speed_gain,
                      double turn_gain, bint want_gradient, double *gradient,
                      const double[:, :, :] neighbours, Work work, double *closest) except? -1:
    """J_i of eq. (10), its gradient (costate, eqs. 19-23, 29) into ``gradient`` (horizon, 2) and
    the closest approach into ``closest``."""
    cdef double total = 0.0
    cdef double dx, dy, rho2, inv, cos2, sin2, bearing_term, s, big_c, big_x, big_y, k, radial, tangential
    cdef double lam_x, lam_y, lam_heading, lam_speed, lam_turn, speed_decay, turn_decay
    cdef double cos_h, sin_h, new_heading, new_speed, new_turn
    cdef Py_ssize_t l
    _rollout(state, sequence, horizon, ts, speed_gain, turn_gain, work)
    for l in range(horizon + 1):
        work.gx[l] = 0.0
        work.gy[l] = 0.0
    for l in range(horizon + 1):
        dx = targets[l, 0] - work.xs[l]
        dy = targets[l, 1] - work.ys[l]
        rho2 = dx * dx + dy * dy
        inv = 1.0 / rho2
        cos2 = (dx * dx - dy * dy) * inv
        sin2 = 2.0 * dx * dy * inv
        bearing_term = b * inv
        s = 0.5 * (a - bearing_term)
        big_c = others_c[l] + 0.5 * (a + bearing_term)
        big_x = others_x[l] + s * cos2
        big_y = others_y[l] + s * sin2
        k = bearing_term * inv
        if rho2 >= rd2:
            total += big_x * big_x + big_y * big_y - big_c * big_c
            if want_gradient:
                radial = 2.0 * k * (big_c + big_x * cos2 + big_y * sin2)
                tangential = 4.0 * s * inv * (big_x * sin2 - big_y * cos2)
                work.gx[l] = -(radial * dx + tangential * dy)
                work.gy[l] = -(radial * dy - tangential * dx)
        else:
            total += a * bearing_term
            if want_gradient:
                work.gx[l] = 2.0 * a * k * dx
                work.gy[l] = 2.0 * a * k * dy
    if want_gradient:
        lam_x = work.gx[horizon]
        lam_y = work.gy[horizon]
        lam_heading = 0.0
        lam_speed = 0.0
        lam_turn = 0.0
        speed_decay = 1.0 - speed_gain
        turn_decay = 1.0 - turn_gain
        for l in range(horizon - 1, -1, -1):
            gradient[2 * l] = speed_gain * lam_speed
            gradient[2 * l + 1] = turn_gain * lam_turn
            if l == 0:
                break
            cos_h = cos(work.headings[l])
            sin_h = sin(work.headings[l])
            new_heading = lam_heading + ts * work.speeds[l] * (cos_h * lam_y - sin_h * lam_x)
            new_speed = speed_decay * lam_speed + ts * (cos_h * lam_x + sin_h * lam_y)
            new_turn = turn_decay * lam_turn + ts * lam_heading
            lam_x += work.gx[l]
            lam_y += work.gy[l]
            lam_heading = new_heading
            lam_speed = new_speed
            lam_turn = new_turn
    closest[0] = _closest(work, horizon + 1, neighbours)
    return total


cdef inline double _sign(double value) noexcept:
    """np.sign of a float (0 for 0; NaN gives 0 as the comparisons are false, like the numba kernel)."""
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


cdef inline void _load(const double[:] state, const double[:, :] start, Py_ssize_t horizon, double *initial,
                       double *sequence) noexcept:
    """The solve's own copies of the state and of the starting sequence (interleaved v, omega)."""
    cdef Py_ssize_t l
    for l in range(5):
        initial[l] = state[l]
    for l in range(horizon):
        sequence[2 * l] = start[l, 0]
        sequence[2 * l + 1] = start[l, 1]


cdef int _check(Py_ssize_t horizon, const double[:] state, Py_ssize_t commands, const double[:, :] targets,
                Py_ssize_t rows, const double[:, :, :] neighbours) except -1:
    """The shapes the unchecked loops rely on."""
    if horizon < 1 or commands < 2 or state.shape[0] < 5 or targets.shape[0] < horizon + 1 \
            or targets.shape[1] < 2 or rows < horizon + 1:
        raise ValueError(f"kernel: inconsistent shapes (horizon {horizon}, state {state.shape[0]}, "
                         f"commands {commands}, targets {targets.shape[0]}x{targets.shape[1]}, "
                         f"neighbour terms {rows})")
    if neighbours.shape[0] > 0 and (neighbours.shape[1] < horizon + 1 or neighbours.shape[2] < 2):
        raise ValueError(f"kernel: neighbour paths of {neighbours.shape[1]} steps for a horizon of {horizon}")
    return 0


def solve(const double[:] state, const double[:, :] warm, const double[:, :] targets, const double[:] others_c,
          const double[:] others_x, const double[:] others_y, double a, double b, double rd2, double ts,
          double speed_gain, double turn_gain, double cruise, double max_change, double max_turn,
          bint normalised, double initial_step, double termination_step, long max_iterations,
          const double[:, :, :] neighbours, double min_separation):
    """Steps 3-7 of Algorithm 1 from ``warm``: (sequence (horizon, 2), cost, iterations, accepted)."""
    return _solve(state, warm, targets, others_c, others_x, others_y, a, b, rd2, ts, speed_gain, turn_gain, cruise,
                  max_change, max_turn, normalised, initial_step, termination_step, max_iterations, neighbours,
                  min_separation)


cdef tuple _solve(const double[:] state, const double[:, :] warm, const double[:, :] targets,
                  const double[:] others_c, const double[:] others_x, const double[:] others_y, double a, double b,
                  double rd2, double ts, double speed_gain, double turn_gain, double cruise, double max_change,
                  double max_turn, bint normalised, double initial_step, double termination_step,
                  long max_iterations, const double[:, :, :] neighbours, double min_separation):
    cdef Py_ssize_t horizon = warm.shape[0], l
    _check(horizon, state, warm.shape[1], targets,
           min(others_c.shape[0], others_x.shape[0], others_y.shape[0]), neighbours)
    result = np.empty((horizon, 2))
    cdef double[:, ::1] out = result
    cdef double *sequence = &out[0, 0]
    cdef double initial[5]
    cdef double cost, closest, candidate_cost, candidate_closest, eta_speed, step_length, scale
    cdef double switch_v, switch_w, gv, gw, dv, dw
    cdef long iterations = 0, accepted = 0
    cdef double *block = NULL
    cdef double *buffers = <double *> malloc(4 * horizon * sizeof(double))
    if buffers == NULL:
        raise MemoryError()
    cdef double *gradient = buffers
    cdef double *candidate = buffers + 2 * horizon
    cdef Work work
    try:
        work = _allocate(horizon + 1, &block)
        _load(state, warm, horizon, initial, sequence)
        cost = _evaluate(initial, sequence, horizon, targets, others_c, others_x, others_y, a, b, rd2, ts,
                         speed_gain, turn_gain, True, gradient, neighbours, work, &closest)
        eta_speed = max_change / max_turn
        step_length = initial_step
        while step_length >= termination_step and iterations < max_iterations:
            scale = 1.0
            if not normalised:
                scale = 0.0
                for l in range(horizon):       # max(scale, |g_v|, |g_w|), left to right as Python's max
                    if fabs(gradient[2 * l]) > scale:
                        scale = fabs(gradient[2 * l])
                    if fabs(gradient[2 * l + 1]) > scale:
                        scale = fabs(gradient[2 * l + 1])
                if scale == 0.0:
                    scale = 1.0
            for l in range(horizon):
                switch_v = 1.0 if max_change - fabs(sequence[2 * l] - cruise) >= 0.0 else -1.0
                switch_w = 1.0 if max_turn - fabs(sequence[2 * l + 1]) >= 0.0 else -1.0
                gv = gradient[2 * l] * switch_v
                gw = gradient[2 * l + 1] * switch_w
                if normalised:
                    dv = eta_speed * _sign(gv)
                    dw = _sign(gw)
                else:
                    dv = gv / scale
                    dw = gw / scale
                candidate[2 * l] = sequence[2 * l] - step_length * dv
                candidate[2 * l + 1] = sequence[2 * l + 1] - step_length * dw
            candidate_cost = _evaluate(initial, candidate, horizon, targets, others_c, others_x, others_y, a, b,
                                       rd2, ts, speed_gain, turn_gain, False, gradient, neighbours, work,
                                       &candidate_closest)
            iterations += 1
            if candidate_cost < cost and _keeps_apart(candidate_closest, closest, min_separation):
                memcpy(sequence, candidate, 2 * horizon * sizeof(double))
                cost = _evaluate(initial, sequence, horizon, targets, others_c, others_x, others_y, a, b, rd2,
                                 ts, speed_gain, turn_gain, True, gradient, neighbours, work, &closest)
                accepted += 1
            else:
                step_length *= 0.5
    finally:
        free(buffers)
        free(block)
    return result, cost, iterations, accepted


cdef double _geometry_evaluate(const double *state, const double *sequence, Py_ssize_t horizon,
                               const double[:, :] targets, const double[:] others_re, const double[:] others_im,
                               double weight, double ts, double speed_gain, double turn_gain, bint want_gradient,
                               double *gradient, const double[:, :, :] neighbours, Work work,
                               double *closest) except? -1:
    """sum_l |Z_l|^2, its gradient with respect to the speed commands into ``gradient`` (horizon,)
    (geometry pass), and the closest approach to a neighbour's predicted position into ``closest``."""
    cdef double total = 0.0
    cdef double dx, dy, rho2, e_re, e_im, z_re, z_im, k, lam_x, lam_y, lam_speed, speed_decay, cos_h, sin_h
    cdef Py_ssize_t l
    _rollout(state, sequence, horizon, ts, speed_gain, turn_gain, work)
    closest[0] = _closest(work, horizon + 1, neighbours)
    for l in range(horizon + 1):
        work.gx[l] = 0.0
        work.gy[l] = 0.0
    for l in range(horizon + 1):
        dx = targets[l, 0] - work.xs[l]
        dy = targets[l, 1] - work.ys[l]
        rho2 = dx * dx + dy * dy
        e_re = (dx * dx - dy * dy) / rho2
        e_im = 2.0 * dx * dy / rho2
        z_re = others_re[l] + weight * e_re
        z_im = others_im[l] + weight * e_im
        total += z_re * z_re + z_im * z_im
        if want_gradient:
            k = -4.0 * weight * (z_re * e_im - z_im * e_re) / rho2
            work.gx[l] = k * dy
            work.gy[l] = -k * dx
    if want_gradient:
        lam_x = work.gx[horizon]
        lam_y = work.gy[horizon]
        lam_speed = 0.0
        speed_decay = 1.0 - speed_gain
        for l in range(horizon - 1, -1, -1):
            gradient[l] = speed_gain * lam_speed
            if l == 0:
                break
            cos_h = cos(work.headings[l])
            sin_h = sin(work.headings[l])
            lam_speed = speed_decay * lam_speed + ts * (cos_h * lam_x + sin_h * lam_y)
            lam_x += work.gx[l]
            lam_y += work.gy[l]
    return total


def geometry_solve(const double[:] state, const double[:, :] start, const double[:, :] targets,
                   const double[:] others_re, const double[:] others_im, double weight, double ts,
                   double speed_gain, double turn_gain, double lower, double upper, double eta_speed,
                   double initial_step, double termination_step, long max_iterations, double good_enough,
                   const double[:, :, :] neighbours, double min_separation):
    """The geometry pass on the speed commands from ``start``: (sequence, cost, iterations, accepted)."""
    cdef Py_ssize_t horizon = start.shape[0], l
    _check(horizon, state, start.shape[1], targets, min(others_re.shape[0], others_im.shape[0]), neighbours)
    result = np.empty((horizon, 2))
    cdef double[:, ::1] out = result
    cdef double *sequence = &out[0, 0]
    cdef double initial[5]
    cdef double cost, closest, candidate_cost, candidate_closest, step_length, g, direction, value
    cdef long iterations = 0, accepted = 0
    cdef double *block = NULL
    cdef double *buffers = <double *> malloc(3 * horizon * sizeof(double))
    if buffers == NULL:
        raise MemoryError()
    cdef double *gradient = buffers
    cdef double *candidate = buffers + horizon
    cdef Work work
    try:
        work = _allocate(horizon + 1, &block)
        _load(state, start, horizon, initial, sequence)
        cost = _geometry_evaluate(initial, sequence, horizon, targets, others_re, others_im, weight, ts,
                                  speed_gain, turn_gain, True, gradient, neighbours, work, &closest)
        step_length = initial_step
        while step_length >= termination_step and iterations < max_iterations and cost > good_enough:
            for l in range(horizon):
                g = gradient[l]
                direction = _sign(g)
                value = sequence[2 * l] - step_length * eta_speed * direction
                if lower > value:               # min(max(value, lower), upper), as Python's max and min
                    value = lower
                if upper < value:
                    value = upper
                candidate[2 * l] = value
                candidate[2 * l + 1] = sequence[2 * l + 1]
            candidate_cost = _geometry_evaluate(initial, candidate, horizon, targets, others_re, others_im, weight,
                                                ts, speed_gain, turn_gain, False, gradient, neighbours, work,
                                                &candidate_closest)
            iterations += 1
            if candidate_cost < cost and _keeps_apart(candidate_closest, closest, min_separation):
                memcpy(sequence, candidate, 2 * horizon * sizeof(double))
                cost = _geometry_evaluate(initial, sequence, horizon, targets, others_re, others_im, weight, ts,
                                          speed_gain, turn_gain, True, gradient, neighbours, work, &closest)
                accepted += 1
            else:
                step_length *= 0.5
    finally:
        free(buffers)
        free(block)
    return result, cost, iterations, accepted


def rollout(const double[:] state, const double[:, :] commands, double ts, double speed_gain,
            double turn_gain):
    """States x_k .. x_{k+N} (shape (N+1, 5)) under the commands, eq. (1):
    :func:`uav_tracking.core.kinematics.rollout`'s arithmetic in the same order, in C (it runs for
    the own path, every neighbour's extrapolation and the separation layer at every step)."""
    cdef Py_ssize_t steps = commands.shape[0], l
    if state.shape[0] != 5 or (steps and commands.shape[1] != 2):
        raise ValueError(f"rollout: state of shape ({state.shape[0]},) and commands of "
                         f"({steps}, {commands.shape[1]}); expected (5,) and (N, 2)")
    out = np.empty((steps + 1, 5))
    cdef double[:, ::1] rows = out
    cdef double x = state[0], y = state[1], heading = state[2], speed = state[3], turn = state[4]
    cdef double nx, ny
    for l in range(steps + 1):
        rows[l, 0] = x
        rows[l, 1] = y
        rows[l, 2] = heading
        rows[l, 3] = speed
        rows[l, 4] = turn
        if l < steps:
            nx = x + ts * speed * cos(heading)
            ny = y + ts * speed * sin(heading)
            heading = heading + ts * turn
            speed = speed + speed_gain * (commands[l, 0] - speed)
            turn = turn + turn_gain * (commands[l, 1] - turn)
            x = nx
            y = ny
    return out


def rollout_positions(const double[:] state, const double[:, :, :] sequences, double ts,
                      double speed_gain, double turn_gain):
    """Positions (C, T+1, 2) of C command sequences (C, T, 2) from one state, eq. (1):
    :func:`uav_tracking.core.safety.rollout_positions`'s arithmetic in the same order, in C (the
    separation layer rolls out the planner's sequence at every step, and 81 candidates when it
    intervenes)."""
    cdef Py_ssize_t count = sequences.shape[0], steps = sequences.shape[1], c, l
    if state.shape[0] != 5 or (count and steps and sequences.shape[2] != 2):
        raise ValueError(f"rollout_positions: state of shape ({state.shape[0]},) and sequences of "
                         f"({count}, {steps}, {sequences.shape[2]}); expected (5,) and (C, T, 2)")
    out = np.empty((count, steps + 1, 2))
    cdef double[:, :, ::1] rows = out
    cdef double x, y, heading, speed, turn, nx, ny
    for c in range(count):
        x, y, heading, speed, turn = state[0], state[1], state[2], state[3], state[4]
        rows[c, 0, 0] = x
        rows[c, 0, 1] = y
        for l in range(steps):
            nx = x + ts * speed * cos(heading)
            ny = y + ts * speed * sin(heading)
            heading = heading + ts * turn
            speed = speed + speed_gain * (sequences[c, l, 0] - speed)
            turn = turn + turn_gain * (sequences[c, l, 1] - turn)
            x = nx
            y = ny
            rows[c, l + 1, 0] = x
            rows[c, l + 1, 1] = y
    return out


def closest_approach(const double[:, :, :] own_paths, const double[:, :] other_path):
    """:func:`uav_tracking.core.safety.closest_approach` in C, its arithmetic in the same order:
    on each segment the relative position r0 + s (r1 - r0) at s = clip(-r0 . d / |d|^2, 0, 1)
    (0 where |d|^2 is not positive), the smallest |r|^2 over the segments (NaN if any is NaN),
    its square root; NaN counts as 0 and +inf as the largest double, as numpy.nan_to_num does."""
    cdef Py_ssize_t count = own_paths.shape[0], samples = own_paths.shape[1], c, t
    if other_path.shape[0] != samples or (count and samples and (own_paths.shape[2] != 2 or other_path.shape[1] != 2)):
        raise ValueError(f"closest_approach: paths of shape ({count}, {samples}, {own_paths.shape[2]}) and "
                         f"({other_path.shape[0]}, {other_path.shape[1]}); expected (C, T+1, 2) and (T+1, 2)")
    if count and samples < 2:
        raise ValueError("closest_approach: a path needs two samples or more")
    out = np.empty(count)
    cdef double[::1] distances = out
    cdef double sx, sy, ex, ey, dx, dy, length2, s, nx, ny, squared, smallest
    cdef bint undefined
    for c in range(count):
        smallest = INFINITY
        undefined = False
        ex = own_paths[c, 0, 0] - other_path[0, 0]
        ey = own_paths[c, 0, 1] - other_path[0, 1]
        for t in range(samples - 1):
            sx, sy = ex, ey
            ex = own_paths[c, t + 1, 0] - other_path[t + 1, 0]
            ey = own_paths[c, t + 1, 1] - other_path[t + 1, 1]
            dx = ex - sx
            dy = ey - sy
            length2 = dx * dx + dy * dy
            if length2 > 0.0:
                s = -(sx * dx + sy * dy) / length2
            else:
                s = 0.0
            if s < 0.0:                   # np.clip(s, 0, 1): NaN stays NaN
                s = 0.0
            elif s > 1.0:
                s = 1.0
            nx = sx + s * dx
            ny = sy + s * dy
            squared = nx * nx + ny * ny
            if squared != squared:
                undefined = True
            elif squared < smallest:
                smallest = squared
        if undefined:
            distances[c] = 0.0
        elif smallest == INFINITY:
            distances[c] = DBL_MAX
        else:
            distances[c] = sqrt(smallest)
    return out


cdef inline double _at_least(double value, double low) noexcept nogil:
    """np.maximum(value, low) for a finite ``low``: NaN stays NaN."""
    return value if (value >= low or value != value) else low


cdef inline double _at_most(double value, double high) noexcept nogil:
    """np.minimum(value, high) for a finite ``high``: NaN stays NaN."""
    return value if (value <= high or value != value) else high


cdef inline void _extrapolate_into(const double[:] state, const double[:, :] sequence, Py_ssize_t first,
                                   Py_ssize_t lag, Py_ssize_t span, double ts, double speed_gain,
                                   double turn_gain, double speed_low, double speed_high, double max_turn_rate,
                                   double *rows) noexcept:
    """One neighbour's (span + 1, 2) positions, row-major into ``rows``."""
    cdef Py_ssize_t horizon = sequence.shape[0], count = lag + span, l, index
    cdef double x = state[0], y = state[1], heading = state[2], speed = state[3], turn = state[4]
    cdef double nx, ny, speed_command, turn_command
    for l in range(count + 1):
        if l >= lag:
            rows[2 * (l - lag)] = x
            rows[2 * (l - lag) + 1] = y
        if l < count:
            index = first + l
            if index < 0:
                index = 0
            elif index > horizon - 1:
                index = horizon - 1
            speed_command = _at_most(_at_least(sequence[index, 0], speed_low), speed_high)
            turn_command = _at_most(_at_least(sequence[index, 1], -max_turn_rate), max_turn_rate)
            nx = x + ts * speed * cos(heading)
            ny = y + ts * speed * sin(heading)
            heading = heading + ts * turn
            speed = speed + speed_gain * (speed_command - speed)
            turn = turn + turn_gain * (turn_command - turn)
            x = nx
            y = ny


def extrapolated_positions(list states, list sequences, list settings, Py_ssize_t span, double ts):
    """Positions (M, span + 1, 2): for each neighbour m, those at steps lag .. lag + span of the
    rollout from ``states[m]`` (5,) under the commands sequences[m][clip(first + l, 0, H - 1)],
    l = 0 .. lag + span - 1, each clipped to the box of eqs. (2)-(3), with ``settings[m]`` =
    (first, lag, speed_gain, turn_gain, speed_low, speed_high, max_turn_rate): the neighbours'
    paths as :func:`~uav_tracking.core.agent._neighbour_paths` computes them with numpy (np.clip
    of the indices, UavLimits.clip, rollout), in the same operations, one neighbour at a time."""
    cdef Py_ssize_t count = len(states), m, first, lag
    cdef double speed_gain, turn_gain, speed_low, speed_high, max_turn_rate
    cdef const double[:] state
    cdef const double[:, :] sequence
    if len(sequences) != count or len(settings) != count or span < 0:
        raise ValueError("extrapolated_positions: as many states, sequences and settings; span >= 0")
    out = np.empty((count, span + 1, 2))
    cdef double[:, :, ::1] rows = out
    for m in range(count):
        state = states[m]
        sequence = sequences[m]
        first, lag, speed_gain, turn_gain, speed_low, speed_high, max_turn_rate = settings[m]
        if state.shape[0] != 5 or sequence.shape[0] < 1 or sequence.shape[1] != 2 or lag < 0:
            raise ValueError("extrapolated_positions: state (5,), sequence (H >= 1, 2), lag >= 0")
        _extrapolate_into(state, sequence, first, lag, span, ts, speed_gain, turn_gain, speed_low, speed_high,
                          max_turn_rate, &rows[m, 0, 0])
    return out


def may_conflict(double own_x, double own_y, list states, list fastest, list ages, double own_fastest,
                 Py_ssize_t steps, double ts, double min_separation, double age_margin_rate):
    """For each neighbour m (its state (5,), fastest speed and the age of that state, s) whether
    it could come within the required distance over the look-ahead:
    :meth:`~uav_tracking.core.safety.SeparationLayer.may_conflict`'s test, in its operations
    (libm's hypot for np.hypot's number), one neighbour at a time; a list of bools."""
    cdef Py_ssize_t count = len(states), m
    cdef const double[:] state
    cdef double their_fastest, age, gap, travel, required
    if len(fastest) != count or len(ages) != count:
        raise ValueError("may_conflict: as many states, speeds and ages")
    out = [False] * count
    for m in range(count):
        state = states[m]
        if state.shape[0] < 2:
            raise ValueError("may_conflict: a state holds x and y")
        their_fastest = fastest[m]
        age = ages[m]
        age = age if age > 0.0 else 0.0
        gap = hypot(state[0] - own_x, state[1] - own_y)
        travel = (own_fastest + their_fastest + 2.0) * <double> steps * ts + their_fastest * age
        required = min_separation + age_margin_rate * age
        out[m] = gap <= required + travel
    return out


def neighbour_fim_terms(const double[:, :] targets, const double[:, :, :] positions,
                        const double[:] range_information, const double[:] bearing_information):
    """(3, L): the sums over the neighbours j, in their order, of
    :func:`~uav_tracking.core.observability.fim_terms` (c, s cos 2beta, s sin 2beta) of their
    radars at ``positions[j]`` (L, 2) seeing ``targets`` (L, 2): PlanningProblem.build's numbers
    (eqs. 7-9), in the same operations; a zero range gives inf or NaN as numpy does."""
    return _neighbour_terms(targets, positions, range_information, bearing_information)


@cython.cdivision(True)
cdef object _neighbour_terms(const double[:, :] targets, const double[:, :, :] positions,
                             const double[:] range_information, const double[:] bearing_information):
    cdef Py_ssize_t count = positions.shape[0], steps = targets.shape[0], j, l
    if targets.shape[1] != 2 or (count and (positions.shape[1] != steps or positions.shape[2] != 2)) \
            or range_information.shape[0] != count or bearing_information.shape[0] != count:
        raise ValueError("neighbour_fim_terms: targets (L, 2), positions (M, L, 2), information (M,)")
    out = np.zeros((3, steps))
    cdef double[:, ::1] terms = out
    cdef double dx, dy, rho2, bearing_term, c, s, a, b
    for j in range(count):
        a = range_information[j]
        b = bearing_information[j]
        for l in range(steps):
            dx = targets[l, 0] - positions[j, l, 0]
            dy = targets[l, 1] - positions[j, l, 1]
            rho2 = dx * dx + dy * dy
            bearing_term = b / rho2
            c = 0.5 * (a + bearing_term)
            s = 0.5 * (a - bearing_term)
            terms[0, l] = terms[0, l] + c
            terms[1, l] = terms[1, l] + s * ((dx * dx - dy * dy) / rho2)
            terms[2, l] = terms[2, l] + s * (2.0 * dx * dy / rho2)
    return out


def all_finite(values):
    """np.isfinite(values).all() for a float64 array of one or two dimensions (ValueError for
    another dtype or shape: the caller asks numpy)."""
    cdef const double[:] row
    cdef const double[:, :] rows
    cdef Py_ssize_t i, j
    if values.ndim == 1:
        row = values
        for i in range(row.shape[0]):
            if not isfinite(row[i]):
                return False
        return True
    if values.ndim == 2:
        rows = values
        for i in range(rows.shape[0]):
            for j in range(rows.shape[1]):
                if not isfinite(rows[i, j]):
                    return False
        return True
    raise ValueError("all_finite: one or two dimensions")


_ndarray = np.ndarray
_float64 = np.dtype(np.float64)


cdef bint _finite_floats(object value, Py_ssize_t rows, Py_ssize_t columns) except -1:
    """``value`` is a float64 ndarray (that very type) of shape (rows,) (columns 0) or (rows,
    columns), every entry finite: what agent._finite_floats keeps as it is."""
    cdef const double[:] row
    cdef const double[:, :] table
    cdef Py_ssize_t i, j
    if type(value) is not _ndarray or value.dtype != _float64 or value.dtype.metadata is not None:
        return False                  # (np.asarray(value, dtype=float) would not give it back as it is)
    if columns == 0:
        if value.ndim != 1 or value.shape[0] != rows:
            return False
        row = value
        for i in range(rows):
            if not isfinite(row[i]):
                return False
        return True
    if value.ndim != 2 or value.shape[0] != rows or value.shape[1] != columns:
        return False
    table = value
    for i in range(rows):
        for j in range(columns):
            if not isfinite(table[i, j]):
                return False
    return True


def clean_reports(list reports, double stamp, double max_age, Py_ssize_t state_size, Py_ssize_t horizon,
                  report_type):
    """UavAgent.valid_reports' checks of each report's state (fresh, a finite (state_size,)
    float64 array), sequence (a finite (horizon, 2) one) and orbit direction (-1, 0 or 1, an int,
    with no claim or a finite claim time >= 0, a float), for the reports that pass them as they
    are: (state, sequence, direction, claim: None for direction 0), a missing part None. None for
    a report with anything else (a part to drop, a list, another dtype, an int stamp): the
    caller checks that one in Python, and counts what it drops. Only reports of ``report_type``
    itself (a subclass may compute its parts)."""
    cdef list out = []
    cdef double age
    for report in reports:
        if type(report) is not report_type:
            out.append(None)
            continue
        state, state_stamp = report.state, report.state_stamp
        if state is not None:
            if state_stamp is not None:
                if type(state_stamp) is not float:
                    out.append(None)
                    continue
                age = stamp - <double> state_stamp
                if not (0.0 <= age <= max_age):
                    out.append(None)
                    continue
            if not _finite_floats(state, state_size, 0):
                out.append(None)
                continue
        sequence = report.sequence
        if sequence is not None and not _finite_floats(sequence, horizon, 2):
            out.append(None)
            continue
        direction, claim = report.orbit_direction, report.orbit_claim_time
        if type(direction) is not int or not -1 <= direction <= 1 or (
                claim is not None and (type(claim) is not float or not isfinite(<double> claim) or not claim >= 0.0)):
            out.append(None)
            continue
        out.append((state, sequence, direction, None if direction == 0 else claim))
    return out


def usable_detections(const double[:, :] detections):
    """The detections (m, 2) with a finite range and bearing and a positive range, as a bool
    array: np.all(np.isfinite(d), axis=1) & (d[:, 0] > 0.0)."""
    cdef Py_ssize_t count = detections.shape[0], i
    if count and detections.shape[1] != 2:
        raise ValueError("usable_detections: (m, 2)")
    out = np.empty(count, dtype=bool)
    cdef unsigned char[::1] flags = out.view(np.uint8)
    for i in range(count):
        flags[i] = isfinite(detections[i, 0]) and isfinite(detections[i, 1]) and detections[i, 0] > 0.0
    return out


def libm_hypot(double x, double y):
    """libm's hypot, which np.hypot calls (Python's math.hypot has its own algorithm)."""
    return hypot(x, y)


def turned(const double[:, :] detections, double angle):
    """radar._turned: [range, bearing] rows (m, 2) with ``angle`` added to each bearing, wrapped
    with atan2(sin, cos) (libm's: the caller uses this only where numpy's are libm's)."""
    cdef Py_ssize_t count = detections.shape[0], i
    cdef double bearing
    if count and detections.shape[1] != 2:
        raise ValueError("turned: (m, 2)")
    out = np.empty((count, 2))
    cdef double[:, ::1] rows = out
    for i in range(count):
        rows[i, 0] = detections[i, 0]
        if angle != 0.0:
            bearing = detections[i, 1] + angle
            rows[i, 1] = atan2(sin(bearing), cos(bearing))
        else:
            rows[i, 1] = detections[i, 1]
    return out


def clip_commands(const double[:, :] commands, double speed_low, double speed_high, double max_turn):
    """(the (n, 2) commands projected onto the box of eqs. (2)-(3), whether any changed):
    np.minimum(np.maximum(c, low), high) per column, bit for bit for finite non-zero bounds (a NaN
    stays NaN and counts as changed, as ``projected != commands`` says; a tie is between equal
    bits), and one call instead of numpy's four and its comparison. At a zero or NaN bound numpy's
    choice between signed zeros or NaNs is its loop's: UavLimits asks numpy there."""
    if commands.shape[1] != 2:
        raise ValueError("clip_commands: (n, 2) commands")
    result = np.empty((commands.shape[0], 2))
    return result, _clip_into(commands, result, speed_low, speed_high, max_turn)


cdef bint _clip_into(const double[:, :] commands, double[:, ::1] out, double speed_low, double speed_high,
                     double max_turn) noexcept:
    """:func:`clip_commands` into ``out`` (which may be ``commands`` itself): whether any changed."""
    cdef Py_ssize_t count = commands.shape[0], i
    cdef double v, w, given_v, given_w
    cdef bint changed = False
    for i in range(count):
        given_v = commands[i, 0]
        given_w = commands[i, 1]
        v = given_v
        if v < speed_low:          # a NaN value stays (as numpy's); a NaN bound is numpy's to clip
            v = speed_low
        if v > speed_high:
            v = speed_high
        w = given_w
        if w < -max_turn:
            w = -max_turn
        if w > max_turn:
            w = max_turn
        out[i, 0] = v
        out[i, 1] = w
        if not (v == given_v and w == given_w):
            changed = True
    return changed


_NO_NEIGHBOURS = np.zeros((0, 1, 2))


def plan(const double[:] state, const double[:, :] warm, const double[:, :] targets,
         const double[:, :, :] positions, const double[:] range_information, const double[:] bearing_information,
         double a, double b, double rd2, double ts, double speed_gain, double turn_gain, double cruise,
         double max_change, double max_turn, bint normalised, double initial_step, double termination_step,
         long max_iterations, double speed_low, double speed_high, double turn_limit):
    """One decision's plan under the paper's objective in one call: the neighbours' FIM sums of
    PlanningProblem.build (:func:`neighbour_fim_terms`), :func:`solve` from ``warm`` without a
    separation rule, then UavLimits.clip_changed's projection (:func:`clip_commands` with
    ``speed_low``, ``speed_high``, ``turn_limit``), each as those functions compute it:
    (projected sequence (horizon, 2), iterations)."""
    terms = _neighbour_terms(targets, positions, range_information, bearing_information)
    cdef double[:, ::1] sums = terms
    sequence, _, iterations, _ = _solve(state, warm, targets, sums[0], sums[1], sums[2], a, b, rd2, ts,
                                        speed_gain, turn_gain, cruise, max_change, max_turn, normalised,
                                        initial_step, termination_step, max_iterations, _NO_NEIGHBOURS, 0.0)
    cdef double[:, ::1] rows = sequence
    _clip_into(rows, rows, speed_low, speed_high, turn_limit)
    return sequence, iterations
