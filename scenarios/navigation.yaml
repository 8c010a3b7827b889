# Ablation mode (paper, "only adaptive"): the ego's MPC drives to its goal and the policy
# chooses only the CBF coefficient gamma of the collision barrier.
asrl: 1
extends: base/navigation.yaml
name: navigation
training:
  frame_stack: 1                    # ablation column of the paper's table
  algorithm:
    name: asrl
    distribution: perturbed_gaussian  # RPO, alpha 0.5
    rpo_alpha: 0.5
