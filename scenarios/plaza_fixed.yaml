# The plaza at a fixed gamma (S-CBF, 0.5 for both groups): the baseline `asrl eval plaza_fixed`
# runs without options, and the family's gamma grid (asrl grid plaza) sets its gammas the same way.
asrl: 1
extends: plaza.yaml
name: plaza_fixed
safety:
  class_k: {gamma: fixed, value: 0.5}
