# Bias sweep of the paper's case (batch LS, where the theory applies); levels come from the CLI.
# a 2 kg rigid-body stage at 1 kHz, the feedback controller of eq. (38), the acceleration
# feedforward of eqs. (39)-(40), eight fourth-order point-to-point tasks, batch-to-batch least squares.
# The paper gives no motion limits; these are typical of a wafer-stage-like long-stroke axis.
name: bias-sweep-batch
seed: 20190701
sample_time: 0.001          # Ts [s]
tasks: 8
plant:
  kind: mass
  mass: 2.0                 # m0 [kg], eq. (37)
feedback:                   # eq. (38): 1.9e8 (s + 15.71) / (s^2 + 1.3e4 s + 3.2e6)
  kind: transfer_function
  num: [1.9e8, 2.9849e9]
  den: [1.0, 1.3e4, 3.2e6]
  discretization: tustin
feedforward:
  basis: [acceleration]     # psi = (1 - 2q^-1 + q^-2) / Ts^2, eq. (40)
  shaper: plant_numerator   # C_r = (q^-1 + q^-2) / 2, eq. (39)
  theta_init: [0.0]         # start with no feedforward at all
reference:
  kind: point_to_point
  distance: 0.1             # [m], alternating back and forth
  limits:
    velocity: 0.5           # [m/s]
    acceleration: 10.0      # [m/s^2]
    jerk: 500.0             # [m/s^3]
    snap: 5.0e4             # [m/s^4]
  dwell: 0.7                # [s] settling after each 0.28 s move: tasks of 0.98 s
noise:
  variance: 1.0e-13         # sigma_v^2 [m^2]; the sweep replaces it by each level
estimator:
  mode: batch               # none | batch | online
  # method: ls (default), eq. (20) after each task
