# The ablation scenario with exactly 5 robots (ego included), as in the paper's grid.
asrl: 1
extends: navigation.yaml
name: navigation_n5
world: {n_agents: 5, max_agents: 7}
