# The square course task (wm_monitor/task/course.py, flight_env.py, scripted_controller.py).
# Defaults of the dataclasses mirror these values; test/test_course.py checks that they agree.
course:
  side: 1.0                  # m, edge of the square (paper: 1 m x 1 m)
  altitude: 1.0              # m, flight altitude of every corner
  origin: [0.0, 0.0]         # m, (x, y) of the square's centre, world ENU
  reach_radius: 0.2          # m, a corner is reached within this distance
  approach_weight: 10.0      # reward per metre of decrease in distance to the current corner
  reach_bonus: 10.0          # reward for reaching the current corner
  termination_penalty: 10.0  # subtracted on the step that crashes / leaves bounds / over-tilts
  bound_horizontal: 2.0      # m, out of bounds beyond this |x|, |y| offset from the origin
  max_altitude: 3.0          # m, out of bounds above
  min_altitude: 0.15         # m, a crash below
  max_tilt: 1.0              # rad (57 deg), excessive tilt beyond
env:
  episode_seconds: 60.0      # 1800 control steps at 30 Hz
# The course envelope (wm_monitor/task/course_envelope.py): the courses the agent is trained and judged
# on when training / evaluation / the nominal suite sample it (train.course_envelope, evaluate_agent
# --envelope). Everything not listed (rewards, reach radius, bounds) is the course section's.
envelope:
  side: [0.5, 2.0]           # m
  altitude: [0.5, 2.0]       # m
  centre_radius: 1.0         # m, the square's centre within this of the world origin
  heading_deg: [0.0, 360.0]  # rotation of the square about its centre
  directions: [counter_clockwise, clockwise]
  start_radius: 0.3          # m, start hovering within this of the first corner (horizontal), at the altitude
