# Multi-agent racing, the paper's second domain. Numbers follow the paper's appendix and the
# authors' code (reference notes section 3) unless a comment says otherwise.
#
# Barrier forms (issue 14). Opponent: the paper's r_dot + sqrt(a_max (1 - v/v_max) (r - D_s))
# reads as the braking-distance condition r - D_s >= r_dot^2 / (2 d) with d = a_max (1 - v/8)
# / 2: it assumes the closing speed can fall at 4.76 m/s^2 at standstill, fading to 0 at
# 8 m/s. The kinematic bicycle brakes at its input bound, |a| <= a_max = 9.51 m/s^2, at every
# speed (v' = a; the bound does not fade), so the assumed braking is deliverable whenever the
# opponent is within 60 deg of the heading (9.51 cos 60 = 4.76). The authors' code assumes
# d = 1 - v/8 <= 1 m/s^2 instead (racing_2opp_authors_opponent: h = r - min(r_dot, 0)^2 /
# (2 (1 - v/8)) - 0.78), a tenth of what the car can brake. S-CBF, built-in controller, 100
# seeded episodes (asrl eval --scenario S --gamma G --episodes 100 --seed 0, code of 23ad2c3:
# track_s walls with the 1 mm robust margin), collision rate (wall / opponent) and win rate:
#   gamma 0.1: paper form 0.13 (0.00 / 0.13), wins 0.85;  authors' form 0.26 (0.03 / 0.23), 0.67
#   gamma 0.5: paper form 0.28 (0.06 / 0.22), wins 0.69;  authors' form 0.17 (0.01 / 0.16), 0.75
#   gamma 0.9: paper form 0.24 (0.01 / 0.23), wins 0.73;  authors' form 0.18 (0.00 / 0.18), 0.74
# Neither dominates (mean over the three: 0.22 vs 0.20): the authors' margin cuts opponent
# contacts at gamma 0.5 and 0.9, but at gamma 0.1 it has more of them and crowds the ego into
# the walls. The paper's
# form stays: it is the paper's equation and its braking is one the car has. (Its remaining
# opponent contacts cannot come from braking the car lacks; one candidate, not measured here:
# opponents are predicted at constant velocity while they slow for corners.) Walls: the paper writes the lateral
# braking term dey^2 / a_brake; ours (and the authors' code) is max(dey, 0)^2 / (2 a_lat):
# the stopping distance of the lateral speed towards that wall only, since moving away from a
# wall needs no room to stop, and v^2 / (2 a) is that distance (the paper's form counts both
# directions, at twice the distance).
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
    # come from the track. The track heading and width at the car are advanced from the
    # context's knot track_s along s (the racing world's docs list the context), as in the
    # car model: the predicted h of the next step is then exact on arcs and where the width
    # changes too (the paper's frozen heading missed by ~kappa v dt on curves). What still
    # misses is sub-millimetre (the Frenet state is re-projected once per control step, the
    # SQP accepts rows within 1e-6) and it counts because h rides at 0 where the raceline
    # meets the margin: robust_margin 1 mm absorbs it (h < 0 on 9.8-28 % of the slack-free
    # RL steps without it, at most 0.035 % with it on every circuit: docs/results/wall_barriers).
    - name: wall_left
      where:
        heading: "track_heading + track_curvature * (ego.s - track_s)"
        dey: "ego.v * sin(ego.psi - heading)"   # lateral speed, to the left
        width: "width_left + width_left_rate * (ego.s - track_s)"
      h: "(width - ego.ey) - max(dey, 0)^2 / (2 * a_lat) - margin"
      params: {a_lat: 1.0, margin: 0.35, width_left: 1.0, width_left_rate: 0.0,
               track_heading: 0.0, track_curvature: 0.0, track_s: 0.0}
      gamma: walls
      robust_margin: 0.001
    - name: wall_right
      where:
        heading: "track_heading + track_curvature * (ego.s - track_s)"
        dey: "ego.v * sin(ego.psi - heading)"
        width: "width_right + width_right_rate * (ego.s - track_s)"
      h: "(width + ego.ey) - max(-dey, 0)^2 / (2 * a_lat) - margin"
      params: {a_lat: 1.0, margin: 0.35, width_right: 1.0, width_right_rate: 0.0,
               track_heading: 0.0, track_curvature: 0.0, track_s: 0.0}
      gamma: walls
      robust_margin: 0.001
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
