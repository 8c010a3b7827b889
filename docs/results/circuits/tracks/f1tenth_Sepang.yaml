asrl_track: 1
name: Sepang
description: f1tenth/Sepang of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Sepang/Sepang_centerline.csv, scale: 1}
