# Multi-robot navigation, the paper's first domain. Numbers follow the authors' code
# (reference notes section 2) unless a comment says otherwise.
asrl: 1
name: navigation_base
description: >
  3 to 7 double-integrator robots start on the border of a 30 m square and cross it to their
  goals. Others drive with an MPC; 40 % of them also run a CBF with an unknown safe distance.
world:
  kind: navigation
  arena_m: 30.0
  dt_s: 0.1
  timeout_steps: 150          # 15 s
  frame_skip: 3               # one decision every 0.3 s
  n_agents: {uniform_int: [3, 7]}
  start_separation_m: 8.0
  goal_separation_m: 8.0
  goal_distance_from_start_m: 15.0
  collision_distance_m: 5.0
  goal_tolerance_m: 1.0
  action_noise: 0.001

dynamics:
  robot: {model: double_integrator}

agents:
  ego:
    dynamics: robot
    params: {a_max: 8.0}
    nominal: {target: goal, horizon: 10}
    safety:
      barriers: [collision]
      # The filter's prediction model (declared, issue 14): the ego as the filter sees it is
      # the double integrator with kd 0.04, ka 0.1 (true 0.06, 0.08: deliberately imperfect,
      # the authors' CBF model values), for the barrier rows and the velocity-bound rows;
      # each neighbour is its own model under zero input (safety.other_prediction), so its
      # drag slows it. The authors' barrier rows instead predict a pure double integrator
      # (no drag, gain 1) and neighbours at constant velocity; their kd/ka enter only their
      # objective and velocity rows (notes 2.6). scenarios/navigation_authors_qp.yaml
      # declares their QP exactly (filter_dynamics, barrier_model, objective).
      filter_model: {kd: 0.04, ka: 0.1}
  others:
    dynamics: robot
    params: {a_max: 4.0}
    nominal: {target: goal, horizon: 12}
    safety:
      barriers: [collision]
      gamma: 0.8
      params:
        D_s: {choice: [0, 0, 0, 5, 6]}    # 60 % non-reactive (notes 2.2)
        a_brake: 3.2                       # 0.8 * a_max
      active_if: "D_s > 0"

safety:
  barriers:
    - name: collision
      for_each: other
      # Braking-distance barrier, paper eq. (cbf:particle_env).
      where:
        dp: "ego.p - other.p"
        dv: "ego.v - other.v"
        dist: "max(norm(dp), 1e-6)"          # guards the division at zero distance
      h: "dot(dp, dv) / dist + sqrt(a_brake * max(dist - D_s, 0))"
      params: {D_s: 5.0, a_brake: 6.4}       # ego: D_s 5, a_brake 0.8 * 8
      gamma: agents
  class_k: {form: linear, gamma: adaptive, range: [0.01, 1.0]}
  other_prediction: zero_input
  infeasible: {policy: slack, slack_penalty: 100.0}

observation: {neighbours: 6}
reward: {kind: progress}

# ASRL training (paper Table "Experiments Hyperparameters", multi-robot navigation columns;
# every other key keeps the schema's paper defaults, see docs/dsl.md#trainconfig).
training:
  total_steps: 1000000
  num_envs: 4
  rollout_workers: auto     # rollouts in worker processes: 2,378 vs 1,471 env steps/s in one process (2 cores)
  pid_kp: 10.0
  pid_ki: 0.1
  pid_kd: 0.1
  cost_limit: 0.25
  frame_stack: 5
  distribution: gaussian
