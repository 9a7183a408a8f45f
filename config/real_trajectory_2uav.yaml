# The paper's real-trajectory run (section 5.3, Figs. 15-17): a car from a pickup point in Beijing
# to the airport, from the GeoLife GPS Trajectories (never commit the data or anything made from
# it: its licence). The vehicle starts at the origin, UAV 1 at (2000, 0) m; sigma_rho = 10 m;
# a Singer EKF with the paper's maneuvering time constant 0.9 (read as tau_m = 0.9 s) and initial
# covariance diag(1e5, 1e3, 10, 1e5, 1e3, 10) (m^2, m^2/s^2, m^2/s^4); the acceleration variance
# is the paper's initial one, 10 m^2/s^4 (the paper gives no other). Paths are relative to the
# directory the command runs in (the repository root).
# A ROS 2 parameters file: every node reads the '/**' section. SI units (m, s, rad).
/**:
  ros__parameters:
    name: real_trajectory_2uav
    time_step: 0.5                 # Ts (s)
    duration: 4085.0               # the pickup-to-airport stretch lasts 68.1 min
    seed: 1
    method: mpc                    # mpc (the paper's method) or lvfg (baseline)
    standoff_radius: 500.0         # r_d (m)
    uav_ids: [1, 2]
    target:
      model: recorded
      trajectory_file: ../shared/data/geolife/20090521231053.plt
      first_fix: 160               # pickup (0-based fix index, see the data's README)
      last_fix: 1002               # airport
    estimator:
      model: singer
      maneuver_time_constant: 0.9  # s
      acceleration_variance: 10.0  # m^2/s^4
      initial_covariance_diagonal: [100000.0, 1000.0, 10.0, 100000.0, 1000.0, 10.0]
      gate_probability: 0.999999   # the paper's radar never lies: a wide gate keeps its numbers (0.999 would
                                   # reject ~4 true detections a mission) and still rejects any gross outlier
    planner:
      horizon: 9                   # N_r
      initial_step: 0.02           # Delta^0
      termination_step: 0.001      # epsilon
      max_iterations: 200
      gradient_normalization: true
      consistent_direction: true
      orbit_direction: auto        # auto: set by the first UAV within r_d + r_turn
    lvfg:
      heading_gain: 0.5            # 1/s
      phase_gain: 30.0             # m/s per rad of phase error
      orbit_direction: ccw
    uav:                           # defaults for every UAV
      cruise_speed: 20.0           # v_c (m/s)
      max_speed_change: 5.0        # Delta v_max (m/s)
      max_turn_rate: 0.5235987755982988   # omega_max = 30 deg/s
      speed_time_constant: 1.0     # tau_v (s)
      turn_rate_time_constant: 0.5 # tau_w (s)
      sigma_range: 10.0            # sigma_rho (m)
      sigma_bearing: 0.017453292519943295 # sigma_beta = 1 deg
    uav1:
      initial_state: [2000.0, 0.0, 0.0, 20.0, 0.0]   # x, y, heading, speed, turn rate
    uav2:
      initial_state: [1900.0, 0.0, 0.0, 20.0, 0.0]
