# Parameters of the `policy` node (ROS 2 params file). Every parameter is also declared in the node
# (policy_node/policy_node.py) with this default and a description; all read-only.
# Dataclass: wm_monitor.runtime.node_configs.PolicyNodeConfig. Topics / QoS: docs/ARCHITECTURE.md.
policy:
  ros__parameters:
    model_path: ""          # agent checkpoint; "" = share/wm_monitor/models/envelope_ai.pt (else the repo's models/)
    course_file: ""         # YAML with a 'course' section, as in training; "" = share/wm_monitor/config/course.yaml
    gravity: 9.81           # m/s^2, nominal g: world acceleration = R * imu specific force - g (= SimConfig.gravity)
    pairing_depth: 10       # odom / imu messages buffered per topic while waiting for the same-stamp partner
    inference_backend: ""   # numpy (fp32 reference) | jit_fp32 | jit_int16 | jit_int8 | jit_int16_imagination | ort_fp32 | ort_int8; "" = the default (docs/inference_speed.md)
