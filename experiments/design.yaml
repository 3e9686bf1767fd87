# The closed-loop design study: at every gamma of Table II (qdot0 = ±0.9, unconstrained J2,
# delta = 0) the regression fit of (14) against the gains minimising the law's own closed-loop
# J2, with their certificates, recoverable impacts and the sensitivity bands of the regression.
# About a minute more than the sweep, which is why paper.yaml does not enable it.
name: design
description: >
  Closed-loop-optimal gains of (14) against the regression fit of Table II, and how far the
  regression gains can be trusted (sensitivity bands at gamma = 700).

model: {}

ocp:
  scheme: radau
  degree: 5
  intervals: 50
  horizon: 5.0
  box: false

sweep:
  gamma: {start: 0, stop: 700, step: 100}
  qdot0: [0.9, -0.9]
  delta: [0.0]

fits:
  - {name: table2, qdot0: [0.9, -0.9]}

design:
  enabled: true

executor:
  kind: process
  workers: 1
