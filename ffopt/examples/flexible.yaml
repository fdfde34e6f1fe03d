# A rigid body with one flexible mode (paper eq. 36, Fig. 3): 2.5 kg, and a 60 Hz mode with
# 2 % damping, well above the 5 Hz bandwidth of the paper's controller (eq. 38).  The
# feedforward basis [acceleration, snap] does not span this plant exactly: even without noise
# a model-mismatch error remains, and the bias under noise is measured against the noise-free
# estimate of the same experiment (there is no theta0).  Compare with basis [acceleration].
name: flexible
seed: 20190701
sample_time: 0.001          # Ts [s]
tasks: 8
plant:
  kind: flexible
  mass: 2.5                 # rigid-body mass [kg]
  modes:
    - frequency: 60.0       # [Hz]
      damping: 0.02         # zeta
      gain: 0.1             # modal gain [m/(N s^2)]
feedback:                   # eq. (38)
  kind: transfer_function
  num: [1.9e8, 2.9849e9]
  den: [1.0, 1.3e4, 3.2e6]
  discretization: tustin
feedforward:
  basis: [acceleration, snap]   # C_ff = theta_1 (1 - q^-1)^2 / Ts^2 + theta_2 (1 - q^-1)^4 / Ts^4
  shaper: plant_numerator       # C_r = B with B(1) = 1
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
  mode: batch               # Procedure 1; the theory applies
