# Out of distribution: opponents drive with the lattice planner.
asrl: 1
extends: racing_2opp.yaml
name: unseen_lattice
agents:
  opponents:
    behaviour: {planner: lattice, speed_scale: 0.6}
