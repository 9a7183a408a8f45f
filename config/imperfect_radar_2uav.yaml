# The paper's scenario with a radar as it is (issue 12): it misses 30% of the time, reports two
# false detections a scan within +-1.5 km of range around the target, a gross outlier (30 sigma)
# 2% of the time, delivers 0.5 s late, and the two radars scan at 2 Hz out of phase.
# A ROS 2 parameters file: every node reads the '/**' section. SI units (m, s, rad).
/**:
  ros__parameters:
    name: imperfect_radar_2uav
    time_step: 0.5                 # Ts (s)
    duration: 1000.0               # mission length (s)
    seed: 1
    method: mpc                    # mpc (the paper's method) or lvfg (baseline)
    standoff_radius: 500.0         # r_d (m)
    uav_ids: [1, 2]
    target:
      model: constant_velocity
      initial_position: [2000.0, 400.0]
      initial_velocity: [4.0, 3.0]
    estimator:
      model: constant_velocity
      noise_density: 0.0           # white-acceleration PSD (m^2/s^3): 0, the truth moves at constant velocity
      initial_velocity_std: 10.0   # m/s
      gate_probability: 0.999      # chi-square validation gate
      association: pda             # probabilistic data association (auto would choose it: clutter is on)
      confirm_hits: 3              # 3-of-4 initiation: with clutter 2-of-3 confirmed a false track
                                   # in 2 of 40 UAV-runs (seeds 1-20)
      confirm_window: 4
      max_misses: 10               # 10 scans (5 s) without a gated detection: track lost, re-initiated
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
      sigma_range: 60.0            # sigma_rho (m)
      sigma_bearing: 0.017453292519943295 # sigma_beta = 1 deg
      detection_probability: 0.7
      clutter_rate: 2.0            # false detections per scan (Poisson) ...
      clutter_window: [1500.0, 3.141592653589793]   # ... uniform within +-1500 m of range, any bearing
      outlier_probability: 0.02
      outlier_scale: 30.0          # an outlier's error in sigmas
      measurement_latency: 0.5     # s: delivered late, stamped at the sensing time
      radar_period: 0.5            # s (2 Hz)
      radar_phase: 0.0
    uav1:
      initial_state: [0.0, 0.0, 0.0, 20.0, 0.0]      # x, y, heading, speed, turn rate
    uav2:
      initial_state: [-100.0, 0.0, 0.0, 20.0, 0.0]
      radar_phase: 0.25            # scans half a period after UAV 1's
