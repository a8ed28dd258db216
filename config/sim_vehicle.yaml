# sim_vehicle: the PyFlyt quadcopter behind MAVLink, PX4-like (sim_bridge/mavlink_vehicle.py).
vehicle:
  connection: "udpout:127.0.0.1:14540"  # sends to the companion's port, as PX4 SITL does
  system_id: 1
  component_id: 1
  real_time_factor: 1.0
  lock_step: false                      # true: wait for the setpoint of each state (deterministic; sim only)
  lock_step_timeout_s: 0.5
  offboard_loss_timeout_s: 1.0          # PX4 COM_OF_LOSS_T; then AUTO.LAND (COM_OBL_RC_ACT = Land)
  default_stream_hz: 10.0
  heartbeat_period_s: 1.0
  home_lat_deg: 47.397742
  home_lon_deg: 8.545594
  home_alt_m: 488.0
  fault_schedule_file: ""
  max_duration_s: 0.0
  tlog_path: ""
  deny_commands: []
  ignore_commands: []
  fake_accept_commands: []
sim:
  seed: 0
  physics_hz: 240
  control_hz: 30
  inner_control_hz: 120
  start_position: [0.0, 0.0, 1.0]
  start_rpy: [0.0, 0.0, 0.0]
  drone_model: cf2x                     # PyFlyt's built-in model, flown when vehicle_file is empty
  vehicle_file: ""                      # airframe file (README "Your airframe"): a path or a shipped name
  gravity: 9.81
