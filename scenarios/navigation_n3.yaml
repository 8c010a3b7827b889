# The ablation scenario with exactly 3 robots (ego included), as in the paper's grid.
asrl: 1
extends: navigation.yaml
name: navigation_n3
world: {n_agents: 3, max_agents: 7}
