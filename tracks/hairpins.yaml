# Technical track (about 113 m long, 2.0 m wide): two tight corners around a chicane,
# then a left and a right hairpin stacked on top of each other, so three legs of the
# track run close together (4.4-4.9 m apart centre to centre), and a wide final turn.
# Driven counter-clockwise.
asrl_track: 1
name: hairpins
width_m: {left: 1.0, right: 1.0}
start: {x_m: 0.0, y_m: 0.0, heading_deg: 0.0}
closure: auto
segments:
  - straight: {length_m: 8.0}
  # T1: left, 90 deg
  - clothoid: {length_m: 1.5, to_radius_m: 3.5, direction: left}
  - arc: {radius_m: 3.5, angle_deg: 65.4, direction: left}
  - clothoid: {length_m: 1.5, to_radius_m: .inf}
  - straight: {length_m: 4.0}
  # T2-T3: chicane, right-left
  - clothoid: {length_m: 1.0, to_radius_m: 3.5, direction: right}
  - arc: {radius_m: 3.5, angle_deg: 38.0, direction: right}
  - clothoid: {length_m: 2.0, to_radius_m: 3.5, direction: left}
  - arc: {radius_m: 3.5, angle_deg: 38.0, direction: left}
  - clothoid: {length_m: 1.0, to_radius_m: .inf}
  - straight: {length_m: 3.0}
  # T4: left, 90 deg
  - clothoid: {length_m: 1.5, to_radius_m: 3.5, direction: left}
  - arc: {radius_m: 3.5, angle_deg: 65.4, direction: left}
  - clothoid: {length_m: 1.5, to_radius_m: .inf}
  - straight: {length_m: 10.0}
  # T5: left hairpin
  - clothoid: {length_m: 1.5, to_radius_m: 2.2, direction: left}
  - arc: {radius_m: 2.2, angle_deg: 140.9, direction: left}
  - clothoid: {length_m: 1.5, to_radius_m: .inf}
  - straight: {length_m: 7.0}
  # T6: right hairpin
  - clothoid: {length_m: 1.5, to_radius_m: 2.4, direction: right}
  - arc: {radius_m: 2.4, angle_deg: 144.2, direction: right}
  - clothoid: {length_m: 1.5, to_radius_m: .inf}
  - straight: {length_m: 14.0}
  # T7: wide final turn onto the start straight
  - arc: {radius_m: 6.755, angle_deg: 180.134, direction: left}
  - straight: {length_m: 5.273}
