# Planar robot with velocity-dependent drag and gain (the paper's navigation robots, after
# Cheng et al. 2020). The authors' simulator writes the drag as kd*v*v, which accelerates
# negative velocity components; we use kd*v*|v| so drag always opposes motion.
name: double_integrator
state: {p: 2, v: 2}
input: {a: 2}
params: {kd: 0.06, ka: 0.08, v_max: 6.0, a_max: 8.0}
ode:
  p: "v"
  v: "-kd * v * abs(v) + (ka * norm(v) + 1) * a"
bounds:
  v: ["-v_max", "v_max"]
  a: ["-a_max", "a_max"]
roles: {position: p, velocity: v}
integrator: euler
