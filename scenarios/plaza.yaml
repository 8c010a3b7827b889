# A third scenario family written from docs/tutorial.md and docs/dsl.md alone, no code of its
# own: unicycle robots (a model declared here) cross a plaza around a fountain and two
# planters (discs) and a fenced-off works zone (a polygon). Entering any of them is a
# collision. Each robot keeps out of them with an order-2 barrier on the squared distance
# (under euler the input reaches a position only after two steps) whose class-K form is
# non-linear, and keeps apart from the other robots with a braking-distance barrier. The
# other robots drive with the registered behaviour mpc_cbf: MPC to their goal, filtered by
# their own barriers (they give way to the zones and to everyone, the ego included).
asrl: 1
name: plaza
description: >
  3 to 5 unicycle robots cross a 20 m plaza with a fountain, two planters and a works zone;
  the policy chooses the gammas of keeping apart and keeping out.
world:
  kind: navigation
  arena_m: 20.0
  dt_s: 0.1
  timeout_steps: 240              # 24 s; a straight crossing at 1.5 m/s takes ~15 s
  frame_skip: 3
  n_agents: {uniform_int: [3, 5]}
  start_separation_m: 3.0
  goal_separation_m: 3.0
  goal_distance_from_start_m: 12.0
  collision_distance_m: 1.0       # two robots of radius 0.5 m touch
  goal_tolerance_m: 0.5
  obstacle_clearance_m: 1.0
  # Radii are grown by the robot's radius (0.5 m): the ego's centre inside one is a collision.
  obstacles:
    - {p: [10, 10], r: 2.5}                                              # fountain
    - {p: [{uniform: [4, 6]}, {uniform: [13, 16]}], r: {uniform: [1.0, 1.5]}}   # planter
    - {p: [{uniform: [14, 16]}, {uniform: [4, 7]}], r: {uniform: [1.0, 1.5]}}   # planter
    - {polygon: [[3, 4], [6, 4], [6, 6], [3, 6]], offset: [0, {uniform: [-1, 1]}]}  # works zone

dynamics:
  walker:
    state: {p: 2, theta: 1, v: 1}
    input: {acc: 1, omega: 1}
    params: {v_max: 1.5, acc_max: 1.5, omega_max: 1.5}
    ode:
      p: "[v * cos(theta), v * sin(theta)]"
      theta: "omega"
      v: "acc"
    bounds:
      v: ["-0.5", "v_max"]
      acc: ["-acc_max", "acc_max"]
      omega: ["-omega_max", "omega_max"]
    roles: {position: p, heading: theta, speed: v}
    integrator: euler

agents:
  ego:
    dynamics: walker
    nominal: {target: goal, horizon: 10}
    safety: {barriers: [keep_apart, keep_out]}
  others:
    dynamics: walker
    params: {v_max: 1.2}
    behaviour: {planner: mpc_cbf}
    nominal: {target: goal, horizon: 10}
    safety:
      barriers: [keep_apart, keep_out]
      gamma: 0.6

safety:
  barriers:
    - name: keep_apart
      for_each: other
      where:
        dp: "ego.p - other.p"
        dv: "ego.v * [cos(ego.theta), sin(ego.theta)] - other.v * [cos(other.theta), sin(other.theta)]"
        dist: "max(norm(dp), 1e-6)"
        closing: "max(-dot(dp, dv) / dist, 0)"
      h: "dist - D_s - closing^2 / (2 * a_brake)"
      params: {D_s: 1.5, a_brake: 1.2}
      gamma: robots
    - name: keep_out
      for_each: obstacle
      where: {dp: "ego.p - obstacle.p"}
      h: "dot(dp, dp) - (obstacle.r + margin)^2"
      params: {margin: 0.3}
      gamma: zones
      order: 2
      inner: [{gamma: 0.3}]
  class_k:
    gamma: adaptive
    range: [0.05, 1.0]
    groups:
      # Near the zone boundary alpha ~ gamma h^2 (a gentle approach), far from it ~ gamma h.
      zones: {form: expression, alpha: "gamma * h * abs(h) / (1 + abs(h))"}
  other_prediction: zero_input
  infeasible: {policy: slack, slack_penalty: 100.0}
  solver: {sqp_iterations: 4}

observation: {neighbours: 4, obstacles: 3}
reward: {kind: progress}

training:
  total_steps: 1000000
  num_envs: 4
  rollout_workers: auto
  cost_limit: 0.25
  frame_stack: 1
  algorithm: {name: asrl}
