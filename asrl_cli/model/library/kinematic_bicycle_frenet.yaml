# The paper's racing model (appendix, eq. dynamics:kinematic_bicycle): the kinematic bicycle
# with slip angle beta as input, plus the Frenet coordinates s (along the centerline) and ey
# (to its left). The racing world writes the track context of the car's s every control step:
# track_heading and track_curvature of the centerline at the arc length track_s. Within a step
# the heading is advanced along s at that curvature, track_heading + track_curvature *
# (s - track_s), so the one-step model is exact on circular arcs (and straights); the paper's
# froze the heading, which misses by ~kappa v dt on curves. F1TENTH parameters (reference notes
# 3.2).
name: kinematic_bicycle_frenet
state: {p: 2, psi: 1, v: 1, s: 1, ey: 1}
input: {a: 1, beta: 1}
params:
  lf: 0.15875
  lr: 0.17145
  a_max: 9.51
  beta_max: 0.22
  v_min: -5.0
  v_max: 20.0
  track_heading: 0.0
  track_curvature: 0.0
  track_s: 0.0
ode:
  p: "[v * cos(psi + beta), v * sin(psi + beta)]"
  psi: "v / lr * sin(beta)"
  v: "a"
  s: "v * cos(psi + beta - (track_heading + track_curvature * (s - track_s))) / (1 - ey * track_curvature)"
  ey: "v * sin(psi + beta - (track_heading + track_curvature * (s - track_s)))"
bounds:
  v: ["v_min", "v_max"]
  a: ["-a_max", "a_max"]
  beta: ["-beta_max", "beta_max"]
roles: {position: p, heading: psi, speed: v}
integrator: rk4
