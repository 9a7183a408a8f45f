# Every inter-UAV message arrives 3 steps (1.5 s) late.
faults:
  link_delay_steps: 3
