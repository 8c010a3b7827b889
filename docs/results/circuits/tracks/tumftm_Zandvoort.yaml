asrl_track: 1
name: Zandvoort_tum
description: tumftm/Zandvoort of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/tumftm/tracks/Zandvoort.csv, scale: 0.2}
