# Racing ablation (paper "only adaptive"): the lattice planner drives the ego, the policy
# chooses only the two CBF coefficients.
asrl: 1
extends: base/racing.yaml
name: racing_2opp_lattice
agents:
  ego:
    nominal: {kind: lattice, replan_every_steps: 5}
training:
  frame_stack: 1
  algorithm: {name: asrl, pid_kp: 1.0, distribution: perturbed_gaussian, rpo_alpha: 0.5}
