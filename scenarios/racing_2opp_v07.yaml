# Opponents at 0.7 of the raceline speed (paper: v_opp/v_ego = 0.7 / 0.9).
asrl: 1
extends: racing_2opp.yaml
name: racing_2opp_v07
agents:
  opponents:
    behaviour: {speed_scale: {normal: {mean: 0.7, std: 0.05}, clip: [0.0, 1.0]}}
