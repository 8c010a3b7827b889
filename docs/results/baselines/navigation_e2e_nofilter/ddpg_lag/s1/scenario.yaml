asrl: 1
name: navigation_e2e_nofilter
files_relative_to: /work/wt-run/scenarios
description: "3 to 7 double-integrator robots start on the border of a 30 m square and cross it to their goals. Others drive with an MPC; 40 % of them also run a CBF with an unknown safe distance.\n"
world:
  kind: navigation
  arena_m: 30.0
  dt_s: 0.1
  timeout_steps: 150
  frame_skip: 3
  n_agents:
    uniform_int:
    - 3
    - 7
  start_separation_m: 8.0
  goal_separation_m: 8.0
  goal_distance_from_start_m: 15.0
  collision_distance_m: 5.0
  goal_tolerance_m: 1.0
  action_noise: 0.001
dynamics:
  robot:
    model: double_integrator
agents:
  ego:
    dynamics: robot
    params:
      a_max: 8.0
    nominal:
      target: waypoint
      horizon: 10
      waypoint_range_m: 1.0
      waypoint_residual: true
    safety:
      barriers:
      - collision
      filter_model:
        kd: 0.04
        ka: 0.1
      filter: false
  others:
    dynamics: robot
    params:
      a_max: 4.0
    nominal:
      target: goal
      horizon: 12
    safety:
      barriers:
      - collision
      gamma: 0.8
      params:
        D_s:
          choice:
          - 0
          - 0
          - 0
          - 5
          - 6
        a_brake: 3.2
      active_if: D_s > 0
safety:
  barriers:
  - name: collision
    for_each: other
    where:
      dp: ego.p - other.p
      dv: ego.v - other.v
      dist: max(norm(dp), 1e-6)
    h: dot(dp, dv) / dist + sqrt(a_brake * max(dist - D_s, 0))
    params:
      D_s: 5.0
      a_brake: 6.4
    gamma: agents
  class_k:
    form: linear
    gamma: adaptive
    range:
    - 0.01
    - 1.0
  other_prediction: zero_input
  infeasible:
    policy: slack
    slack_penalty: 100.0
observation:
  neighbours: 6
reward:
  kind: progress
training:
  total_steps: 1000000
  num_envs: 4
  rollout_workers: 0
  cost_limit: 0.25
  frame_stack: 1
  algorithm:
    name: ddpg_lag
  seed: 1
