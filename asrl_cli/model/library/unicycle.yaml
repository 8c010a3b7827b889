# Unicycle: heading theta, forward speed v, inputs are acceleration and turn rate.
name: unicycle
state: {p: 2, theta: 1, v: 1}
input: {acc: 1, omega: 1}
params: {v_max: 3.0, acc_max: 2.0, omega_max: 2.0}
ode:
  p: "[v * cos(theta), v * sin(theta)]"
  theta: "omega"
  v: "acc"
bounds:
  v: ["-v_max", "v_max"]
  acc: ["-acc_max", "acc_max"]
  omega: ["-omega_max", "omega_max"]
roles: {position: p, heading: theta, speed: v}
integrator: rk4
