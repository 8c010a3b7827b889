asrl_track: 1
name: General1
description: asrl_paper/General1 of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/asrl_paper/General1/General1_centerline.csv, scale: 1}
