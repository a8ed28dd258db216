# A 600 g-class quadcopter (the paper's real vehicle is a 600 g quad) for the PyFlyt sim.
# Format and units: README "Your airframe", sim_bridge/airframe.py. Every number and where it is from:
#
# Propulsion, arm and inertia: the AscTec Hummingbird as the RotorS simulator models it
# (ethz-asl/rotors_simulator, rotors_description/urdf/hummingbird.xacro; numbers there "taken from
# Novel Dynamic Inversion Architecture Design for Quadrocopter Control", J. Wang et al.):
#   mass 0.68 kg + 4 rotors x 0.009 kg = 0.716 kg; arm_length 0.17 m; body inertia ixx = iyy =
#   0.007, izz = 0.012 kg m^2; motor_constant 8.54858e-06 N/(rad/s)^2; moment_constant 0.016 m;
#   max_rot_velocity 838 rad/s; time_constant_up 0.0125 s, time_constant_down 0.025 s;
#   body 0.1 x 0.1 x 0.12 m.
# What we changed, and why:
#   mass_kg 0.6: the paper's 600 g; the inertia scaled with the mass (x 0.6 / 0.716: the same
#     geometry, a lighter build): 0.007 -> 5.866e-3, 0.012 -> 1.0056e-2.
#   X layout: RotorS flies the Hummingbird "+"; PyFlyt's QuadX is an X, so the 0.17 m arms sit at
#     45 deg: motor_x_m = motor_y_m = 0.17 / sqrt(2) = 0.1202 (340 mm motor-to-motor diagonal, an
#     F330/F450-size frame). ixx = iyy, so the inertia does not change with the rotation.
#   max_thrust_n = motor_constant x 838^2 = 6.003 N per motor (24 N total: thrust to weight 4.1 at
#     0.6 kg; 3.4 at the Hummingbird's 0.716 kg). thrust_coef = motor_constant (speed in rad/s);
#     torque_coef = 0.016 x motor_constant = 1.36777e-07 N m/(rad/s)^2.
#   time_constant_s 0.02: PyFlyt has one time constant; RotorS's up (0.0125 s) and down (0.025 s)
#     bracket it. (PyFlyt's biased motor noise bounds it: sim_bridge.airframe.check_motor_model.)
#   noise_ratio 0.02: PyFlyt's cf2x value (a sim knob, not an airframe property).
#   drag: not in RotorS's model (it has rotor drag). Body drag coef_xyz kept (3.0), the area scaled
#     from the cf2x's 4e-4 m^2 by the squared size ratio (0.17 m / 0.0396 m)^2 = 18.4: 7.4e-3, taken
#     as 7.0e-3 m^2; coef_pqr scaled with the roll inertia (x 5.866e-3 / 1.4e-5): 4.2e-2, so the
#     rotational damping per unit inertia is the cf2x's.
#   controller: PyFlyt's cf2x cascade. ang_vel gains scaled by the cf2x's rate authority over this
#     airframe's (VehicleSpec.rate_authority: 4.68 roll/pitch, 34.9 yaw), so the rate loops have the
#     cf2x's gain; then roll/pitch x 1.3 (the slower motors: a 1 rad/s step is then tracked to 0.96,
#     the cf2x's 0.95) and yaw x 0.5 (yaw authority is small: full gain drives the thrust mixer into
#     saturation). z_vel gains x 1.066 (the cf2x's vertical acceleration per unit of thrust command
#     over this airframe's). Position, attitude and height loops are in SI units: unchanged.
airframe:
  name: quad_600g
  description: "600 g-class X quad: AscTec Hummingbird propulsion, arms and inertia (RotorS), 0.6 kg"
  mass_kg: 0.6
  inertia_kg_m2: {ixx: 5.866e-3, iyy: 5.866e-3, izz: 1.0056e-2}
  frame:
    motor_x_m: 0.1202
    motor_y_m: 0.1202
    collision_box_m: [0.1, 0.1, 0.12]
  motors:
    max_thrust_n: 6.003
    thrust_coef: 8.54858e-6
    torque_coef: 1.36777e-7
    time_constant_s: 0.02
    noise_ratio: 0.02
  drag:
    coef_xyz: 3.0
    area_m2: 7.0e-3
    coef_pqr: 4.2e-2
  controller:
    ang_vel: {kp: [0.24, 0.24, 1.4], ki: [3.0e-6, 3.0e-6, 4.7e-3], kd: [6.1e-4, 6.1e-4, 0.0], lim: [1.0, 1.0, 1.0]}
    ang_pos: {kp: [2.0, 2.0, 2.0], ki: [0.0, 0.0, 0.0], kd: [0.0, 0.0, 0.0], lim: [3.0, 3.0, 3.0]}
    lin_vel: {kp: [0.8, 0.8], ki: [0.3, 0.3], kd: [0.5, 0.5], lim: [0.4, 0.4]}
    lin_pos: {kp: [1.0, 1.0], ki: [0.0, 0.0], kd: [0.0, 0.0], lim: [2.0, 2.0]}
    z_pos: {kp: 1.0, ki: 0.0, kd: 0.0, lim: 1.0}
    z_vel: {kp: 2.13, ki: 0.533, kd: 0.0533, lim: 1.0}
