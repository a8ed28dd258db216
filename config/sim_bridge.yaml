# Parameters of the sim_bridge node (ROS params file). Every parameter is also declared in the node
# with this default and a description; names and meaning: docs/ARCHITECTURE.md, "ROS interface".
sim_bridge:
  ros__parameters:
    # --- simulator (sim_bridge.quadcopter.SimConfig)
    seed: 0
    physics_hz: 240
    control_hz: 30
    inner_control_hz: 120
    start_position: [0.0, 0.0, 1.0]
    start_rpy: [0.0, 0.0, 0.0]
    drone_model: cf2x          # PyFlyt's built-in model, flown when vehicle_file is empty
    vehicle_file: ""           # airframe file (README "Your airframe"): a path or a shipped name (quad_600g)
    gravity: 9.81
    max_body_rate: 3.141592653589793
    landing_hold_s: 1.0
    landing_descent_rate: 0.3
    landing_max_touchdown_speed: 1.0
    # --- stepping (sim_bridge.stepping.BridgeConfig)
    lock_step: true            # false: real time on a wall timer
    real_time_factor: 1.0      # sim s per wall s when stepping on a timer
    command_timeout_s: 0.5     # wall s; then the fallback is flown and counted; <= 0: wait forever
    timeout_fallback: hover    # hover | hold_last
    max_steps: 0               # 0: no limit
    fault_schedule_file: ""    # YAML with a top-level 'faults' list; empty: no faults
    diagnostics_period_s: 1.0
    sync_prediction_topic: ""  # lock-step: also wait for the world model's prediction (demo: world_model/prediction)
    min_subscribers: 0         # start gate: first state once this many subscribers match odom (demo: the suite)
    first_state_resend_s: 1.0  # lock-step: wall s between re-sends of the first state until the first step
                               # (an answer sent before its writer matched reaches nobody); 0: never
    # --- fail-safes (sim_bridge.failsafe); each lands like an emergency stop, reason in /diagnostics stop_reason
    require_monitor: true      # arming check (no first state before the monitor's monitor/heartbeat) and
                               # watchdog; false: neither, for a bridge flown without a monitor (tests, benchmarks)
    monitor_timeout_s: 0.5     # sim s: land when step time - newest heartbeat stamp exceeds this while airborne
    command_loss_land_s: 1.0   # sim s of consecutive fallback steps (no command) while airborne, then land
    # --- frames and covariances (ground truth: small, not zero)
    odom_frame_id: odom
    base_frame_id: base_link
    covariance:
      pose: [1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6]
      twist: [1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6]
      imu_orientation: [1.0e-6, 1.0e-6, 1.0e-6]
      imu_angular_velocity: [1.0e-6, 1.0e-6, 1.0e-6]
      imu_linear_acceleration: [1.0e-4, 1.0e-4, 1.0e-4]
