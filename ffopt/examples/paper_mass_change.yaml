# The paper's case study with a payload: the moving mass goes from 2 kg to 2.5 kg at the start
# of task 5 (plant.changes), the parameter-varying situation where the paper claims online
# learning is more robust.  Online RLS with forgetting, updating only while the reference
# excites the regressor (so the dwells neither drag theta to zero nor wind P up).
# Compare: --set estimator="{mode: batch}" (Procedure 1, exact one task after the change).
name: paper_mass_change
seed: 20190701
sample_time: 0.001          # Ts [s]
tasks: 8
plant:
  kind: mass
  mass: 2.0                 # m0 [kg], eq. (37)
  changes:
    - from_task: 5          # from the first sample of task 5 on ...
      mass: 2.5             # ... the stage carries a 0.5 kg payload
feedback:                   # eq. (38)
  kind: transfer_function
  num: [1.9e8, 2.9849e9]
  den: [1.0, 1.3e4, 3.2e6]
  discretization: tustin
feedforward:
  basis: [acceleration]     # eq. (40)
  shaper: plant_numerator   # C_r = B of the 2 kg plant, eq. (39): theta0 = 2, then 2.5
  theta_init: [0.0]
reference:
  kind: point_to_point
  distance: 0.1
  limits:
    velocity: 0.5
    acceleration: 10.0
    jerk: 500.0
    snap: 5.0e4
  dwell: 0.7
noise:
  variance: 1.0e-13         # the paper's noisy case
estimator:
  mode: online
  forgetting: 0.99          # lambda: a memory of about 100 samples
  update: moving            # hold theta and P in the dwells (conditional updating)
