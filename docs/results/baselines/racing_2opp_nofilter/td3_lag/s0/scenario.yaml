asrl: 1
name: racing_2opp_nofilter
files_relative_to: /work/wt-run/scenarios
description: "The ego starts behind its opponents on a ~165 m track and tries to finish ahead of them within 15 s without touching a wall or a car. Opponents follow the raceline.\n"
world:
  kind: racing
  track: general
  dt_s: 0.01
  control_period_s: 0.02
  rl_step_s: 0.1
  timeout_s: 15.0
  start:
    section:
    - 0.0
    - 0.4
    gap_m:
    - 3.0
    - 4.0
    lateral_m: 0.33
    ego: back
dynamics:
  car:
    model: kinematic_bicycle_frenet
agents:
  ego:
    dynamics: car
    nominal:
      kind: local_plan
      lookahead_min_m: 0.5
      lookahead_max_m: 1.5
      lookahead_scale_mps: 8.0
      v_max_mps: 8.0
    safety:
      barriers:
      - wall_left
      - wall_right
      - opponent
      filter: false
  opponents:
    count: 2
    dynamics: car
    behaviour:
      planner: pure_pursuit
      speed_scale:
        normal:
          mean: 0.6
          std: 0.05
        clip:
        - 0.0
        - 1.0
safety:
  barriers:
  - name: wall_left
    where:
      heading: track_heading + track_curvature * (ego.s - track_s)
      dey: ego.v * sin(ego.psi - heading)
      width: width_left + width_left_rate * (ego.s - track_s)
    h: (width - ego.ey) - max(dey, 0)^2 / (2 * a_lat) - margin
    params:
      a_lat: 1.0
      margin: 0.35
      width_left: 1.0
      width_left_rate: 0.0
      track_heading: 0.0
      track_curvature: 0.0
      track_s: 0.0
    gamma: walls
    robust_margin: 0.001
  - name: wall_right
    where:
      heading: track_heading + track_curvature * (ego.s - track_s)
      dey: ego.v * sin(ego.psi - heading)
      width: width_right + width_right_rate * (ego.s - track_s)
    h: (width + ego.ey) - max(-dey, 0)^2 / (2 * a_lat) - margin
    params:
      a_lat: 1.0
      margin: 0.35
      width_right: 1.0
      width_right_rate: 0.0
      track_heading: 0.0
      track_curvature: 0.0
      track_s: 0.0
    gamma: walls
    robust_margin: 0.001
  - name: opponent
    for_each: other
    where:
      dp: ego.p - other.p
      dv: ego.v * [cos(ego.psi), sin(ego.psi)] - other.v * [cos(other.psi), sin(other.psi)]
      dist: max(norm(dp), 1e-6)
      brake: a_max * max(1 - ego.v / v_brake_max, 0)
    h: dot(dp, dv) / dist + sqrt(brake * max(dist - D_s, 0))
    params:
      a_max: 9.51
      v_brake_max: 8.0
      D_s: 0.78
    gamma: opponents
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
  solver:
    sqp_iterations: 4
observation: {}
reward:
  kind: relative_progress
training:
  total_steps: 1000000
  num_envs: 2
  rollout_workers: 0
  cost_limit: 0.25
  frame_stack: 5
  algorithm:
    name: td3_lag
  seed: 0
