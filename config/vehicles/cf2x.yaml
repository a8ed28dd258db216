# The Crazyflie 2.x in X configuration: PyFlyt 0.29's built-in model (PyFlyt/models/vehicles/cf2x/:
# cf2x.urdf and cf2x.yaml), number for number. The sim's default airframe (vehicle_file empty) IS
# that built-in model; this file generates the same model (test_airframe.py: bit for bit), and is the
# template to copy for your airframe. Format and units: README "Your airframe", sim_bridge/airframe.py.
# PyFlyt's sources for these numbers (its URDF): Förster, "System identification of the Crazyflie
# 2.0 nano quadrocopter" (ETH 2015); Luis & Le Ny, arXiv:1608.05786; Landry, MIT 2015.
airframe:
  name: cf2x
  description: "Bitcraze Crazyflie 2.x (27 g), PyFlyt's cf2x"
  mass_kg: 0.027
  inertia_kg_m2: {ixx: 1.4e-5, iyy: 1.4e-5, izz: 2.17e-5}
  frame:
    motor_x_m: 0.028            # motors at (+-0.028, +-0.028) m: 79 mm motor-to-motor diagonal
    motor_y_m: 0.028
    collision_box_m: [0.09, 0.09, 0.02]
  motors:
    max_thrust_n: 0.5           # per motor; PyFlyt's total_thrust 2.0 N (thrust to weight 7.5)
    thrust_coef: 3.16e-10       # N/rpm^2
    torque_coef: 7.94e-12       # N m/rpm^2 (0.0251 m of reaction torque per N of thrust)
    time_constant_s: 0.01
    noise_ratio: 0.02
  drag:
    coef_xyz: 3.0
    area_m2: 4.0e-4
    coef_pqr: 1.0e-4
  controller:                   # PyFlyt's control_params for the cf2x
    ang_vel: {kp: [4.0e-2, 4.0e-2, 8.0e-2], ki: [5.0e-7, 5.0e-7, 2.7e-4], kd: [1.0e-4, 1.0e-4, 0.0], lim: [1.0, 1.0, 1.0]}
    ang_pos: {kp: [2.0, 2.0, 2.0], ki: [0.0, 0.0, 0.0], kd: [0.0, 0.0, 0.0], lim: [3.0, 3.0, 3.0]}
    lin_vel: {kp: [0.8, 0.8], ki: [0.3, 0.3], kd: [0.5, 0.5], lim: [0.4, 0.4]}
    lin_pos: {kp: [1.0, 1.0], ki: [0.0, 0.0], kd: [0.0, 0.0], lim: [2.0, 2.0]}
    z_pos: {kp: 1.0, ki: 0.0, kd: 0.0, lim: 1.0}
    z_vel: {kp: 2.0, ki: 0.5, kd: 0.05, lim: 1.0}
