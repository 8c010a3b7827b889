asrl_track: 1
name: Sakhir
description: f1tenth/Sakhir of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Sakhir/Sakhir_centerline.csv, scale: 1}
