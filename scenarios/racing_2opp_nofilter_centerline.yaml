# racing_2opp_nofilter with the lateral half of the action switched off: every local-plan
# target lies on the centreline and the policy chooses only the target speed. This is the
# action the authors' baselines had in effect (their waypoint wrapper rotates the offset for a
# raceline heading convention but is given tangent headings, so the offset moves the goal
# along the track; reference notes 3.5). Without lateral control and without the safety
# layer, the only way past a slower opponent is not to reach it, which is the experiment that
# tests why the paper's unfiltered racing baselines end at cost 0.53-0.77 while ours
# (racing_2opp_nofilter, with lateral control) stay near the limit.
#   asrl train racing_2opp_nofilter_centerline --set training.algorithm.name=ppo_lag --seed 0
asrl: 1
extends: racing_2opp_nofilter.yaml
name: racing_2opp_nofilter_centerline
agents:
  ego:
    nominal: {lateral: centerline}
