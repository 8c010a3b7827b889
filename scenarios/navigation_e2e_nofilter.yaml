# End-to-end navigation without the safety layer, for the safe-RL baselines (paper section
# "Comparison End-to-End"): navigation_e2e's observation, reward, cost, termination and
# waypoint action (with its residual head start, which every algorithm gets), and no CBF
# filter on the ego, hence no gamma head. The ego's barrier is still evaluated and reported.
#   asrl train navigation_e2e_nofilter --set training.algorithm.name=td3_lag --seed 1
asrl: 1
extends: navigation_e2e.yaml
name: navigation_e2e_nofilter
agents:
  ego:
    safety: {filter: false}
training:
  algorithm: {name: ppo_lag}
