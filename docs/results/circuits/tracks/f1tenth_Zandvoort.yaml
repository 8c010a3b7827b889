asrl_track: 1
name: Zandvoort
description: f1tenth/Zandvoort of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Zandvoort/Zandvoort_centerline.csv, scale: 1}
