"""MAVLink side of the suite (pure: pymavlink, no rclpy): links and tlogs, the vehicle's telemetry
turned into the suite's readings on the control-step grid, the e-stop ladder, the bridge's core.

MAVLink 2 is required (ODOMETRY has message id 331, beyond MAVLink 1's 255): ``MAVLINK20`` is set
before pymavlink's ``mavutil`` is first imported, here, so every module of the package gets the v2
dialect (pymavlink picks the wire protocol from that variable at import time).
"""
import os

os.environ.setdefault("MAVLINK20", "1")
