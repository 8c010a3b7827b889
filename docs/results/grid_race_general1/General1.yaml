asrl_track: 1
name: General1
description: >-
  The paper's own track (the authors' General1 centerline and raceline, in ../shared/tracks beside
  the repository), imported each time this file is read: the data stays out of the repository.
import:
  centerline: ../../../../shared/tracks/asrl_paper/General1/General1_centerline.csv
  raceline: ../../../../shared/tracks/asrl_paper/General1/General1_raceline.csv
