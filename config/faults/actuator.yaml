# Motor 2 (front-left, clockwise; PyFlyt QuadX index) loses 30 % of its thrust from 6 s to 12 s.
faults:
  - type: actuator
    start: 6.0
    end: 12.0
    motor: 2
    factor: 0.7
