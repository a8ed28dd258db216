# Parameters of the `world_model` node (ROS 2 params file). Every parameter is also declared in the
# node (wm_monitor/ros/world_model_node.py) with this default and a description; all read-only.
# Dataclass: wm_monitor.runtime.node_configs.WorldModelNodeConfig. Topics / QoS: docs/ARCHITECTURE.md.
world_model:
  ros__parameters:
    model_path: ""          # agent checkpoint; "" = share/wm_monitor/models/envelope_ai.pt (else the repo's models/)
    course_file: ""         # YAML with a 'course' section, as in training; "" = share/wm_monitor/config/course.yaml
    gravity: 9.81           # m/s^2, nominal g (= SimConfig.gravity)
    pairing_depth: 10       # odom / imu / command messages buffered while waiting for a partner
    horizon: 16             # predicted steps n per base step (paper: 16)
    control_hz: 30.0        # control rate; row i of a prediction has time_from_start (i + 1) / control_hz
    command_wait_s: 0.05    # wall s to wait for the command stamped t; then the actor's own action (counted)
    publish_path: true      # also publish world_model/predicted_path (nav_msgs/Path) for RViz
    inference_backend: ""   # numpy (fp32 reference) | jit_fp32 | jit_int16 | jit_int8 | jit_int16_imagination | ort_fp32 | ort_int8; "" = the default (docs/inference_speed.md)
