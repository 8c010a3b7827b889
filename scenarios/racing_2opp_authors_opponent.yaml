# racing_2opp with the opponent barrier of the authors' code instead of the paper's equation
# (reference notes 3.8, step 7), written in the DSL only, for comparison:
#
#   h = r - min(r_dot, 0)^2 / (2 b_long) - d_safe,   b_long = 1 - v / 8,   d_safe 0.78 m
#
# with r the distance and r_dot the range rate. As a braking-distance condition
# r - d_safe >= r_dot^2 / (2 d) it assumes the closing speed falls at d = 1 - v/8 <= 1 m/s^2;
# the paper's form (racing_2opp) assumes d = 9.51 (1 - v/8) / 2 <= 4.76 m/s^2; the car can
# brake at 9.51 m/s^2 at every speed (kinematic bicycle: v' = a, |a| <= a_max). See
# scenarios/base/racing.yaml for the derivation and the measured collision rates of both.
# b_long vanishes at 8 m/s, where the authors' code divides by zero; here it is held at
# b_min 0.01 m/s^2 above that speed. Not reproduced: the authors constrain only opponents
# within -0.3 to 5 m ahead along the track (a row that appears and vanishes is not a barrier);
# every opponent has a row here, as in racing_2opp.
#
# `extends` replaces lists whole, so the wall barriers are restated: they must stay equal to
# racing_2opp's (tests/test_racing_barrier_forms.py checks it).
asrl: 1
extends: racing_2opp.yaml
name: racing_2opp_authors_opponent
safety:
  barriers:
    - name: wall_left
      where:
        heading: "track_heading + track_curvature * (ego.s - track_s)"
        dey: "ego.v * sin(ego.psi - heading)"   # lateral speed, to the left
        width: "width_left + width_left_rate * (ego.s - track_s)"
      h: "(width - ego.ey) - max(dey, 0)^2 / (2 * a_lat) - margin"
      params: {a_lat: 1.0, margin: 0.35, width_left: 1.0, width_left_rate: 0.0,
               track_heading: 0.0, track_curvature: 0.0, track_s: 0.0}
      gamma: walls
      robust_margin: 0.001
    - name: wall_right
      where:
        heading: "track_heading + track_curvature * (ego.s - track_s)"
        dey: "ego.v * sin(ego.psi - heading)"
        width: "width_right + width_right_rate * (ego.s - track_s)"
      h: "(width + ego.ey) - max(-dey, 0)^2 / (2 * a_lat) - margin"
      params: {a_lat: 1.0, margin: 0.35, width_right: 1.0, width_right_rate: 0.0,
               track_heading: 0.0, track_curvature: 0.0, track_s: 0.0}
      gamma: walls
      robust_margin: 0.001
    - name: opponent
      for_each: other
      where:
        dp: "ego.p - other.p"
        dv: "ego.v * [cos(ego.psi), sin(ego.psi)] - other.v * [cos(other.psi), sin(other.psi)]"
        dist: "max(norm(dp), 1e-6)"
        closing: "dot(dp, dv) / dist"                  # range rate, negative when closing
        b_long: "max(1 - ego.v / v_brake_max, b_min)"
      h: "dist - min(closing, 0)^2 / (2 * b_long) - D_s"
      params: {v_brake_max: 8.0, b_min: 0.01, D_s: 0.78}
      gamma: opponents
