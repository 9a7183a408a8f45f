# 30% of the messages on every inter-UAV link (states, estimates, control sequences) are lost.
faults:
  link_drop_probability: 0.3
