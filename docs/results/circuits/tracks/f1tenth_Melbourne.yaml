asrl_track: 1
name: Melbourne
description: f1tenth/Melbourne of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Melbourne/Melbourne_centerline.csv, scale: 1}
