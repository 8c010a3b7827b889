# Planar point that sets its velocity directly.
name: single_integrator
state: {p: 2}
input: {u: 2}
params: {u_max: 2.0}
ode:
  p: "u"
bounds:
  u: ["-u_max", "u_max"]
roles: {position: p}
integrator: euler
