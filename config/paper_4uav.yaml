# The paper's scenario (Table 1) with 4 UAVs (Figs. 12-13) with the values the paper leaves out (design notes):
# standoff radius 500 m, a 1000 s mission, tau_v = 1.0 s, tau_w = 0.5 s.
# A ROS 2 parameters file: every node reads the '/**' section. SI units (m, s, rad).
/**:
  ros__parameters:
    name: paper_4uav
    time_step: 0.5                 # Ts (s)
    duration: 1000.0               # mission length (s)
    seed: 1
    method: mpc                    # mpc (the paper's method) or lvfg (baseline)
    standoff_radius: 500.0         # r_d (m)
    uav_ids: [1, 2, 3, 4]
    target:
      model: constant_velocity
      initial_position: [2000.0, 400.0]
      initial_velocity: [4.0, 3.0]
    estimator:
      model: constant_velocity
      noise_density: 0.0           # white-acceleration PSD (m^2/s^3): 0, the truth moves at constant velocity
      initial_velocity_std: 10.0   # m/s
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
      sigma_range: 60.0            # sigma_rho (m)
      sigma_bearing: 0.017453292519943295 # sigma_beta = 1 deg
    uav1:
      initial_state: [-0.0, 0.0, 0.0, 20.0, 0.0]      # x, y, heading, speed, turn rate
    uav2:
      initial_state: [-100.0, 0.0, 0.0, 20.0, 0.0]
    uav3:
      initial_state: [-200.0, 0.0, 0.0, 20.0, 0.0]
    uav4:
      initial_state: [-300.0, 0.0, 0.0, 20.0, 0.0]
