# Kinematic bicycle with the slip angle beta as input (paper appendix, eq. dynamics:
# kinematic_bicycle): relative degree one in (a, beta). F1TENTH parameters (reference notes 3.2).
name: kinematic_bicycle
state: {p: 2, psi: 1, v: 1}
input: {a: 1, beta: 1}
params: {lf: 0.15875, lr: 0.17145, a_max: 9.51, beta_max: 0.22, v_min: -5.0, v_max: 20.0}
ode:
  p: "[v * cos(psi + beta), v * sin(psi + beta)]"
  psi: "v / lr * sin(beta)"
  v: "a"
bounds:
  v: ["v_min", "v_max"]
  a: ["-a_max", "a_max"]
  beta: ["-beta_max", "beta_max"]
roles: {position: p, heading: psi, speed: v}
integrator: rk4
