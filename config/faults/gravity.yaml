# Gravity +50 % from 8 s on, as in the paper's Walker experiment.
faults:
  - type: gravity
    start: 8.0
    factor: 1.5
