# The paper's practical claims on a MuJoCo robot with real foot contact (see sim/ and
# experiments/validation.py): the pendulum model against the simulator, the largest survivable
# impact per controller, the peak-power reduction of (14), and a Monte Carlo over model error,
# velocity noise and delay. A small sweep gives the Table II fits (±0.9) at the controllers' γ.
name: mujoco
description: >
  Table II fits at gamma = 0, 100, 400, 700 (qdot0 = ±0.9, unconstrained), then the MuJoCo
  validation of the LQR, the fitted regulator (14) and u* replayed open loop.

model: {}            # Table I

ocp:
  scheme: radau
  degree: 5
  intervals: 50
  horizon: 5.0
  box: false

sweep:
  gamma: [0, 100, 400, 700]
  qdot0: [0.9, -0.9]
  delta: [0.0]

fits:
  - {name: table2, qdot0: [0.9, -0.9]}

validation:
  fit: table2
  gammas: [100, 400, 700]
  optimal_gammas: [700]
  duration: 5.0
  power_qdot0: 0.5     # inside the LQR's x_cop limit (0.742 rad/s), so both keep the foot flat
  cross_check:
    duration: 2.0        # the CoP peaks within the first second
    qdot0: [0.1, 0.3]
    elastic: [false, true]
    onset: true
    onset_tol: 0.005
    cop_margin: 0.0005
    onset_elastic: [false]
    onset_friction: [1.0, 3.0]   # the robot's, and one high enough that the foot cannot slip
  recovery:
    duration: 3.0        # every fall seen near the limits happens within 2.5 s
    tol: 0.03
    saturate: [false, true]
    elastic: [false, true]
    directions: [1, -1]
  monte_carlo:
    samples: 20
    duration: 3.0
    seed: 0
    qdot0: 1.4           # near the limit (1.44-1.50 nominal), where robustness matters
    mass: 0.1
    com_height: 0.1
    inertia: 0.1
    friction: [0.6, 1.2]
    spring: 0.2
    noise: 0.01
    delay: 0.005
    elastic: true
    saturate: true
    chunk: 4
  render: true         # frames of one impact per controller (EGL; skipped without GL)
  render_qdot0: 1.2

executor:
  kind: process
  workers: 2
