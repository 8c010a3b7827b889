# racing_2opp on a mix of circuits (issue 11, beyond the paper): every episode draws its track
# from our `general` and six F1TENTH circuits; everything else (observation, reward, opponents,
# training block) is racing_2opp's, so the only difference to policies/racing_2opp.pt is the
# tracks it trained on. Held out for the comparison: F1TENTH Hockenheim, IMS, Shanghai and
# Zandvoort, the paper's General1 and the three full-scale TUM circuits at 0.2.
# The circuits are imported from ../shared/tracks beside the repository when the file is read
# (docs/results/circuits/tracks/: `import:` track files, no third-party data here).
asrl: 1
extends: ../../../scenarios/racing_2opp.yaml
name: racing_mix
world:
  track:
    choice:
      - general
      - ../circuits/tracks/f1tenth_Austin.yaml
      - ../circuits/tracks/f1tenth_BrandsHatch.yaml
      - ../circuits/tracks/f1tenth_Melbourne.yaml
      - ../circuits/tracks/f1tenth_Sakhir.yaml
      - ../circuits/tracks/f1tenth_Sepang.yaml
      - ../circuits/tracks/f1tenth_Spa.yaml
