# The ablation scenario with the ego's CBF-QP as the authors' code builds it (reference notes
# 2.1 and 2.6), for comparison with `navigation`. Three declared differences from ours:
#
# - Barrier rows: the authors linearise with vd+ ~ vd + u dt, i.e. they predict the ego as a
#   pure double integrator (no drag, input gain 1) and every neighbour at constant velocity.
#   Ours predict the ego with the filter model (drag kd v|v|, gain 1 + ka |v|, kd 0.04,
#   ka 0.1) and each neighbour with its own model under zero input (its drag slows it).
#   Here `barrier_model: {kd: 0, ka: 0}` gives their rows exactly.
# - Velocity rows: theirs are the err model's next velocity, v - kd v*v dt + (ka ||v|| + 1)
#   u dt within +-v_max, with their drag written kd v*v (it accelerates negative components,
#   notes 2.1); `authors_filter_robot` below is that model. Ours use kd v|v|.
# - Objective: theirs tracks the MPC's predicted next velocity through the err model,
#   ||x1(u) - x_nom,1||^2; ours keeps the input close to the MPC's first input.
#   `objective: predicted_state` gives theirs (the same minimiser: B = (ka ||v|| + 1) dt I).
#
# Not reproduced: their one shared slack priced 1e9 * s^2 (ours: every row hard first, then an
# L1 slack per row where no input meets the rows), and their osqp's early stops (notes 2.6).
# tests/test_authors_qp.py checks the rows against the notes' restatement to 1e-12 and the
# solution against their QP solved exactly.
asrl: 1
extends: navigation.yaml
name: navigation_authors_qp

dynamics:
  authors_filter_robot:
    state: {p: 2, v: 2}
    input: {a: 2}
    params: {kd: 0.04, ka: 0.1, v_max: 6.0, a_max: 8.0}
    ode:
      p: "v"
      v: "-kd * v * v + (ka * norm(v) + 1) * a"   # the authors' kd v*v (notes 2.1)
    bounds:
      v: ["-v_max", "v_max"]
      a: ["-a_max", "a_max"]
    integrator: euler

agents:
  ego:
    safety:
      filter_dynamics: authors_filter_robot   # velocity rows and objective: their err model
      filter_model: {kd: 0.04, ka: 0.1}
      barrier_model: {kd: 0.0, ka: 0.0}       # barrier rows: pure double integrator
      objective: predicted_state
