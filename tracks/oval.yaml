# Simple oval: two 15 m straights joined by two 7 m-radius semicircles (74 m long,
# 2.4 m wide), driven counter-clockwise. Pure arcs, so its geometry is analytic.
asrl_track: 1
name: oval
width_m: {left: 1.2, right: 1.2}
start: {x_m: 0.0, y_m: 0.0, heading_deg: 0.0}   # middle of the bottom straight
closure: strict
segments:
  - straight: {length_m: 7.5}
  - arc: {radius_m: 7.0, angle_deg: 180.0, direction: left}
  - straight: {length_m: 15.0}
  - arc: {radius_m: 7.0, angle_deg: 180.0, direction: left}
  - straight: {length_m: 7.5}
