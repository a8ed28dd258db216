# The paper's simulated experiment (Fig. "exp_sim"): at control step 240 (= 8.0 s at 30 Hz) a
# sudden force briefly acts on the quadcopter flying the 1 m square. The paper gives no magnitude;
# we ask for a 1 m/s horizontal velocity change over 0.1 s (about 0.27 N on the 27 g Crazyflie,
# roughly its weight), converted with the vehicle mass by the simulator.
faults:
  - type: push
    name: push_paper
    start: 8.0          # s since reset (step 240)
    duration: 0.1       # s
    delta_v: [0.8, 0.6, 0.0]   # m/s, world ENU
