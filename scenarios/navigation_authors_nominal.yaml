# navigation_authors_qp with the authors' nominal controllers too (reference notes 2.5): every
# robot's MPC is the QP with its input and state bounds over the horizon, solved by osqp
# (ours: the unconstrained LQ problem by Riccati, its first input saturated). Together with
# navigation_authors_qp this is the authors' navigation ego and its neighbours' nominal.
# Measured against our default (7 robots, gamma 0.5, 100 seeded episodes) in README's
# deviations; osqp per robot makes it several times slower than `navigation`.
asrl: 1
extends: navigation_authors_qp.yaml
name: navigation_authors_nominal
agents:
  ego:
    nominal: {constrained: true}
  others:
    nominal: {constrained: true}
