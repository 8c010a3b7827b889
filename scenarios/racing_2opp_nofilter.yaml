# End-to-end racing without the safety layer, for the safe-RL baselines (paper section
# "Comparison End-to-End"): racing_2opp's observation, reward, cost, termination and local-plan
# action, and no CBF filter on the ego, hence no gamma heads. The wall and opponent barriers
# are still evaluated and reported.
#   asrl train racing_2opp_nofilter --set training.algorithm.name=td3_lag --seed 1
asrl: 1
extends: base/racing.yaml
name: racing_2opp_nofilter
agents:
  ego:
    safety: {filter: false}
training:
  algorithm: {name: ppo_lag}
