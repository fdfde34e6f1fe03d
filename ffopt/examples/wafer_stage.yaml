# A long-stroke wafer stage at 10 kHz (docs/theory.md §1b): a 20 kg rigid body with two flexible
# modes at 450 and 1100 Hz, a PID-type controller with roll-off and a notch (80 Hz bandwidth),
# fourth-order moves over 0.3 m and encoder noise of 1 nm (variance 1e-18 m^2).  The basis
# [acceleration, snap] does not span the modes (there is no theta0: the reference is the
# noise-free estimate); the shaper is the rigid body's (q^-1 + q^-2)/2, well-conditioned at
# any rate, where the plant numerator's coefficients would sum to ~1e5 times its DC gain.
# Compare batch LS with IV: `ffopt run wafer_stage.yaml --set estimator.method=iv`.
name: wafer-stage
seed: 20261216
sample_time: 1.0e-4         # Ts [s], 10 kHz
tasks: 4
plant:
  kind: flexible
  mass: 20.0                # rigid-body mass [kg]
  modes:
    - frequency: 450.0      # [Hz]
      damping: 0.02
      gain: 0.01            # modal gain [m/(N s^2)]
    - frequency: 1100.0
      damping: 0.01
      gain: 0.02
feedback:                   # k (s + wi)(s/wz + 1) wl^2 notch(1100 Hz) / (s (s/wp + 1)(s^2 + 2 zl wl s + wl^2))
  kind: transfer_function
  num: [1.346583274e+15, 1.240922063e+18, 6.455337419e+22, 1.482916385e+25, 6.771841615e+26]
  den: [1.0, 17844.24627, 226369246.5, 1.368344197e+12, 5.847818407e+15, 6.398504385e+18, 0.0]
  discretization: tustin
feedforward:
  basis: [acceleration, snap]
  shaper: rigid_body        # (q^-1 + q^-2)/2
  theta_init: [0.0, 0.0]
reference:
  kind: point_to_point
  distance: 0.3             # [m], back and forth
  limits:
    velocity: 1.0           # [m/s]
    acceleration: 20.0      # [m/s^2]
    jerk: 2000.0            # [m/s^3]
    snap: 1.0e6             # [m/s^4]
  dwell: 0.1                # [s]
noise:
  variance: 1.0e-18         # sigma_v^2 [m^2] (1 nm encoder noise)
estimator:
  mode: batch               # Procedure 1
