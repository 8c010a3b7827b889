asrl_track: 1
name: Spa
description: f1tenth/Spa of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Spa/Spa_centerline.csv, scale: 1}
