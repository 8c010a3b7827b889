# navigation_authors_qp with the authors' nominal controllers too (reference notes 2.5): every
# robot's MPC is the QP with its input and state bounds over the horizon, solved by osqp
# (ours: the unconstrained LQ problem by Riccati, its first input saturated). Together with
# navigation_authors_qp this is the authors' navigation ego and its neighbours' nominal.
#
# Issue 14 (7 robots, gamma 0.5, S-CBF, success rate; one change at a time):
#   asrl, `asrl eval --gamma 0.5 --episodes 100 --seed 0`, scenario navigation_n7 (+ --set):
#     default 0.45 (seeds 1, 2: 0.56, 0.55) | ego constrained 0.48 | others constrained 0.45 |
#     navigation_authors_qp 0.48 | this scenario 0.49
#   the authors' code, their env and evaluation loop, 100 episodes (seeds 42..141), with one
#   part swapped in memory: as shipped 0.64 | ego MPC unconstrained, first input saturated 0.61
#   | others' MPC unconstrained 0.63 | ego QP tracks the first input 0.62 | all three 0.61 |
#   others' filter output clipped to their input bound (their osqp returns up to 9.2 m/s^2
#   against 4) 0.63
#   the same 300 initial conditions (the authors' seeds 42..341, replayed in asrl): their code
#   0.65; asrl default 0.59, navigation_authors_qp 0.61, this scenario 0.61.
# So neither the nominal nor the objective explains the gap of the 100-episode comparison
# (0.43 vs 0.65): most of it is which episodes are drawn; on identical starts 0.04-0.06 stay.
# This scenario is ~58x slower per RL step than `navigation` (osqp per robot, `asrl bench`).
asrl: 1
extends: navigation_authors_qp.yaml
name: navigation_authors_nominal
agents:
  ego:
    nominal: {constrained: true}
  others:
    nominal: {constrained: true}
