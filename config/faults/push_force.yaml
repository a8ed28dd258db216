# A push given as a force instead of a velocity change: 0.2 N east for 0.15 s (impulse 0.03 N s).
faults:
  - type: push
    start: 6.0
    duration: 0.15
    force: [0.2, 0.0, 0.0]   # N, world ENU
