asrl_track: 1
name: Hockenheim_tum
description: tumftm/Hockenheim of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/tumftm/tracks/Hockenheim.csv, scale: 0.2}
