# A mass-damper 1 / (m s^2 + c s), m = 2 kg, c = 5 N s/m, with the feedforward basis
# [velocity, acceleration]: theta0 = [c, m] in the span of the basis (ZOH keeps the pole at
# z = 1 and one real pole), so batch LS recovers it exactly without noise.  Swap the basis for
# [acceleration] to see the model-mismatch error of a basis that does not span the plant.
name: mass-damper
seed: 20190701
sample_time: 0.001          # Ts [s]
tasks: 8
plant:
  kind: transfer_function
  num: [1.0]
  den: [2.0, 5.0, 0.0]      # m s^2 + c s
feedback:                   # eq. (38)
  kind: transfer_function
  num: [1.9e8, 2.9849e9]
  den: [1.0, 1.3e4, 3.2e6]
  discretization: tustin
feedforward:
  basis: [velocity, acceleration]
  shaper: plant_numerator
  theta_init: [0.0, 0.0]
reference:
  kind: point_to_point
  distance: 0.1             # [m], back and forth
  limits:
    velocity: 0.5           # [m/s]
    acceleration: 10.0      # [m/s^2]
    jerk: 500.0             # [m/s^3]
    snap: 5.0e4             # [m/s^4]
  dwell: 0.7                # [s]
noise:
  variance: 0.0             # sigma_v^2 [m^2]
estimator:
  mode: batch
