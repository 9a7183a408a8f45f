# UAV 2 is lost at 300 s (in the ROS run its process is killed with SIGKILL).
faults:
  lost_uavs: [2]
  loss_times: [300.0]
