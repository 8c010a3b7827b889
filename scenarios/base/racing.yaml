# Multi-agent racing, the paper's second domain. Numbers follow the paper's appendix and the
# authors' code (reference notes section 3) unless a comment says otherwise.
asrl: 1
name: racing_base
description: >
  The ego starts behind its opponents on a ~165 m track and tries to finish ahead of them
  within 15 s without touching a wall or a car. Opponents follow the raceline.
world:
  kind: racing
  track: general
  dt_s: 0.01              # 100 Hz simulation, RK4
  control_period_s: 0.02  # planners and safety filter
  rl_step_s: 0.1          # ego decisions
  timeout_s: 15.0
  start: {section: [0.0, 0.4], gap_m: [3.0, 4.0], lateral_m: 0.33, ego: back}

dynamics:
  car: {model: kinematic_bicycle_frenet}

agents:
  ego:
    dynamics: car
    nominal: {kind: local_plan, lookahead_min_m: 0.5, lookahead_max_m: 1.5,
              lookahead_scale_mps: 8.0, v_max_mps: 8.0}
    safety: {barriers: [wall_left, wall_right, opponent]}
  opponents:
    count: 2
    dynamics: car
    behaviour:
      planner: pure_pursuit
      speed_scale: {normal: {mean: 0.6, std: 0.05}, clip: [0.0, 1.0]}

safety:
  barriers:
    # Walls (paper eq. cbf:f110_wall): lateral distance to the boundary minus the distance
    # needed to stop the lateral motion, minus a margin (0.35 m: at least the footprint's
    # half-diagonal 0.33 m, so h >= 0 keeps the car off the wall at any heading). Widths
    # come from the track.
    - name: wall_left
      where:
        dey: "ego.v * sin(ego.psi - track_heading)"   # lateral speed, to the left
      h: "(width_left - ego.ey) - max(dey, 0)^2 / (2 * a_lat) - margin"
      params: {a_lat: 1.0, margin: 0.35, width_left: 1.0, track_heading: 0.0}
      gamma: walls
    - name: wall_right
      where:
        dey: "ego.v * sin(ego.psi - track_heading)"
      h: "(width_right + ego.ey) - max(-dey, 0)^2 / (2 * a_lat) - margin"
      params: {a_lat: 1.0, margin: 0.35, width_right: 1.0, track_heading: 0.0}
      gamma: walls
    # Opponents (paper eq. cbf:f110_opponent), braking that fades with speed:
    # a_max (1 - v / v_max), guarded at v >= v_max and at zero distance in the expression.
    - name: opponent
      for_each: other
      where:
        dp: "ego.p - other.p"
        dv: "ego.v * [cos(ego.psi), sin(ego.psi)] - other.v * [cos(other.psi), sin(other.psi)]"
        dist: "max(norm(dp), 1e-6)"
        brake: "a_max * max(1 - ego.v / v_brake_max, 0)"
      h: "dot(dp, dv) / dist + sqrt(brake * max(dist - D_s, 0))"
      params: {a_max: 9.51, v_brake_max: 8.0, D_s: 0.78}
      gamma: opponents
  class_k: {form: linear, gamma: adaptive, range: [0.01, 1.0]}
  other_prediction: zero_input      # opponents drive straight at constant speed (paper: CVM)
  infeasible: {policy: slack, slack_penalty: 100.0}
  solver: {sqp_iterations: 4}       # rows re-linearised at the solution where they miss

observation: {}
reward: {kind: relative_progress}

# Training (paper Table "Experiments Hyperparameters", multi-agent racing columns). The ASRL
# scenarios set its racing gain (training.algorithm.pid_kp: 1) themselves, so that a scenario
# extending this base can train another algorithm (racing_2opp_nofilter).
training:
  total_steps: 1000000
  num_envs: 2
  rollout_workers: auto     # rollouts in worker processes: 943 vs 533 env steps/s in one process (2 cores)
  cost_limit: 0.25
  frame_stack: 5
