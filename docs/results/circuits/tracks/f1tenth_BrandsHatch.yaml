asrl_track: 1
name: BrandsHatch
description: f1tenth/BrandsHatch of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/BrandsHatch/BrandsHatch_centerline.csv, scale: 1}
