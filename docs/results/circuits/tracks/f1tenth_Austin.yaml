asrl_track: 1
name: Austin
description: f1tenth/Austin of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Austin/Austin_centerline.csv, scale: 1}
