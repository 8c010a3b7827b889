# The ablation scenario with exactly 7 robots (ego included), as in the paper's grid.
asrl: 1
extends: navigation.yaml
name: navigation_n7
world: {n_agents: 7, max_agents: 7}
