# Out of distribution: opponents drive by follow-the-gap on a LiDAR scan.
asrl: 1
extends: racing_2opp.yaml
name: unseen_ftg
agents:
  opponents:
    behaviour: {planner: follow_the_gap, speed_scale: 0.6}
