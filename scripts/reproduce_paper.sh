#!/usr/bin/env bash
# The paper's experiments with the shipped policies: ablation grids (both domains; racing also
# on the paper's General1), the generalisation sweeps (racing), the learning curves, and one
# report of all of it.
#
#   bash scripts/reproduce_paper.sh            # writes runs/paper/* and report/
#
# Every command resumes: run it again after an interruption and only missing cells run.
# Wall times on this 2-core machine are in docs/results/index.md (and the closing notes).
set -euo pipefail
cd "$(dirname "$0")/.."
ASRL="${ASRL:-.venv/bin/asrl}"
OUT="${OUT:-runs/paper}"
WORKERS="${WORKERS:-2}"

# Ablation (paper: adaptive gamma with a built-in nominal controller vs fixed-gamma families,
# 10 gammas, 100 episodes each): navigation with 3/5/7 robots, MPC nominal.
"$ASRL" grid navigation --gammas 10 --vary world.n_agents=3,5,7 --episodes 100 \
    --policy policies/navigation.pt --workers "$WORKERS" --out "$OUT/grid_nav"

# Racing with the lattice planner as nominal, opponents at 0.5/0.6/0.7 of the raceline speed
# (v_opp / v_ego = 0.56 / 0.67 / 0.78 against the ego's 0.9).
"$ASRL" grid racing_2opp_lattice --gammas 10 \
    --vary agents.opponents.behaviour.speed_scale=0.5,0.6,0.7 --episodes 100 \
    --policy policies/racing_2opp_lattice.pt --workers "$WORKERS" --out "$OUT/grid_race"

# The same racing ablation on the paper's own track, General1 (issue 11), with the authors'
# raceline. The committed track file only names the authors' files in ../shared/tracks beside
# the repository and imports them when read, so the data stays out of the repository (with the
# data elsewhere, `asrl track import` it and pass that file instead).
"$ASRL" grid racing_2opp_lattice --gammas 10 \
    --vary agents.opponents.behaviour.speed_scale=0.5,0.6,0.7 --episodes 100 \
    --set world.track=docs/results/grid_race_general1/General1.yaml \
    --policy policies/racing_2opp_lattice.pt --workers "$WORKERS" --out "$OUT/grid_race_general1"

# Beyond the paper (issue 12): the scenario family written in YAML only, its gamma grid next
# to its adaptive policy.
"$ASRL" grid plaza --gammas 10 --episodes 100 \
    --policy policies/plaza.pt --workers "$WORKERS" --out "$OUT/grid_plaza"

# Generalisation of the end-to-end racing policy (trained with 2 pure-pursuit opponents):
# opponent count 1..10 in 60 s races from the back of the grid (paper figure: mean rank).
"$ASRL" sweep --policy policies/racing_2opp.pt --scenario racing_nopp \
    --vary agents.opponents.count=1..10 --set world.timeout_s=60 --gamma 0.5 \
    --episodes 10 --workers "$WORKERS" --out "$OUT/gen_count"

# In-distribution planner at other speeds, and the two planners never seen in training.
for scenario in racing_2opp unseen_ftg unseen_lattice; do
    "$ASRL" sweep --policy policies/racing_2opp.pt --scenario "$scenario" \
        --vary agents.opponents.behaviour.speed_scale=0.5,0.6,0.7,0.8 --gamma 0.5 \
        --episodes 30 --workers "$WORKERS" --out "$OUT/gen_speed_$scenario"
done

"$ASRL" report "$OUT"/grid_nav "$OUT"/grid_race "$OUT"/grid_race_general1 "$OUT"/grid_plaza \
    "$OUT"/gen_count \
    "$OUT"/gen_speed_* \
    ${RUNS:-} --out report/
