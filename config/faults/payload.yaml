# A payload is picked up at 6 s: mass +30 %, inertia +30 % (inertia_factor defaults to mass_factor).
faults:
  - type: payload
    start: 6.0
    mass_factor: 1.3
    inertia_factor: 1.3
