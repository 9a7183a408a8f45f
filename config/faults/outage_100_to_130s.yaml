# No inter-UAV message gets through from 100 s to 130 s.
faults:
  outage_start: 100.0
  outage_end: 130.0
