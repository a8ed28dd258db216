# Sustained wind load from the south-west from 6 s on, until the end of the flight.
faults:
  - type: wind
    start: 6.0
    force: [0.03, 0.03, 0.0]   # N, world ENU (about 16 % of the vehicle's weight in total)
