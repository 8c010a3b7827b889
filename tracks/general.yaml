# General-purpose race track, comparable in size to the paper's "General1" track
# (about 165 m long, 2.2 m wide): a long main straight, a hairpin, a pair of fast
# sweepers, a medium left-hander and a chicane. Driven counter-clockwise.
#
# Curvature is continuous except at a few straight/arc joins: clothoids ease into the
# tight corners and link the two halves of the chicane.
asrl_track: 1
name: general
width_m: {left: 1.1, right: 1.1}
start: {x_m: 0.0, y_m: 0.0, heading_deg: 0.0}   # start/finish line, on the main straight
closure: auto
segments:
  - straight: {length_m: 18.0}
  # T1: hairpin
  - clothoid: {length_m: 2.0, to_radius_m: 4.0, direction: left}
  - arc: {radius_m: 4.0, angle_deg: 151.4, direction: left}
  - clothoid: {length_m: 2.0, to_radius_m: .inf}
  - straight: {length_m: 10.0}
  # T2-T3: fast sweepers, right then left
  - clothoid: {length_m: 3.0, to_radius_m: 12.0, direction: right}
  - arc: {radius_m: 12.0, angle_deg: 62.0, direction: right}
  - clothoid: {length_m: 3.0, to_radius_m: .inf}
  - straight: {length_m: 3.0}
  - arc: {radius_m: 14.0, angle_deg: 62.0, direction: left}
  - straight: {length_m: 6.0}
  # T4: medium left-hander
  - clothoid: {length_m: 2.0, to_radius_m: 6.0, direction: left}
  - arc: {radius_m: 6.0, angle_deg: 70.9, direction: left}
  - clothoid: {length_m: 2.0, to_radius_m: .inf}
  - straight: {length_m: 2.0}
  # T5-T6: chicane, right-left
  - clothoid: {length_m: 1.5, to_radius_m: 4.5, direction: right}
  - arc: {radius_m: 4.5, angle_deg: 40.0, direction: right}
  - clothoid: {length_m: 3.0, to_radius_m: 4.5, direction: left}
  - arc: {radius_m: 4.5, angle_deg: 40.0, direction: left}
  - clothoid: {length_m: 1.5, to_radius_m: .inf}
  - straight: {length_m: 4.0}
  # T7: long final left-hander onto the main straight
  - arc: {radius_m: 11.342, angle_deg: 104.277, direction: left}
  - straight: {length_m: 29.242}
