asrl_track: 1
name: Shanghai
description: f1tenth/Shanghai of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/Shanghai/Shanghai_centerline.csv, scale: 1}
