# Parameters of the mavlink_bridge node (ROS params file): an autopilot (PX4 / ArduPilot) or the
# sim_vehicle on the suite's topics. Every parameter is declared in the node with this default and
# a description; meaning: README "A real vehicle", wm_monitor/mavlink/bridge.py.
mavlink_bridge:
  ros__parameters:
    connection: "udpin:0.0.0.0:14540"   # PX4 SITL / a TELEM port forwarded to UDP; serial:/dev/ttyACM0:921600
    source_system: 1
    source_component: 191               # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: 1
    target_component: 1                 # MAV_COMP_ID_AUTOPILOT1
    autopilot: px4                      # px4 | ardupilot
    control_hz: 30                      # the monitor's step grid
    pose_source: odometry               # odometry | attitude_position (ArduPilot)
    imu_source: highres_imu             # highres_imu | scaled_imu | raw_imu (ArduPilot)
    stream_rate_hz: 60.0                # requested per telemetry message (MAV_CMD_SET_MESSAGE_INTERVAL)
    interval_request_period_s: 2.0
    heartbeat_period_s: 1.0
    autopilot_timeout_s: 3.0            # no autopilot HEARTBEAT this long: STALE upstream
    clock_resync_s: 0.5
    clock_drift_ppm: 100.0
    max_pending_steps: 4
    max_body_rate: 3.141592653589793
    command_history: 32
    request_offboard: false             # true: ask for OFFBOARD / GUIDED once setpoints stream (sim, SITL)
    offboard_after_setpoints: 10
    require_monitor: true               # no setpoint before the monitor's heartbeat; watchdog while flying
    monitor_timeout_s: 0.5
    tlog_path: ""
    clock: system                       # system (a real vehicle) | vehicle (sim_vehicle --lock-step: its time is /clock)
    sync_prediction: false              # true: setpoints wait for the world model's prediction (lock-step sim only)
    first_state_resend_s: 1.0           # no setpoint yet and no new state this long (wall s): publish it again; 0.0: never
    poll_period_s: 0.01                 # timers; input is read as it arrives
    diagnostics_period_s: 1.0
    odom_frame_id: odom
    base_frame_id: base_link
    ladder:
      ack_timeout_s: 0.5
      max_attempts: 3
      descent_timeout_s: 3.0
      descent_min_drop_m: 0.2
      allow_termination: false          # flight termination = motors off: only if you mean it
      retry_period_s: 1.0
    covariance:
      pose: [1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6]
      twist: [1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6]
      imu_orientation: [1.0e-6, 1.0e-6, 1.0e-6]
      imu_angular_velocity: [1.0e-6, 1.0e-6, 1.0e-6]
      imu_linear_acceleration: [1.0e-4, 1.0e-4, 1.0e-4]
