asrl_track: 1
name: Hockenheim
description: f1tenth/Hockenheim of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Hockenheim/Hockenheim_centerline.csv, scale: 1}
