asrl_track: 1
name: YasMarina_tum
description: tumftm/YasMarina of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/tumftm/tracks/YasMarina.csv, scale: 0.2}
