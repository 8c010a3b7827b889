asrl_track: 1
name: IMS
description: f1tenth/IMS of ../shared/tracks, imported when read (not in the repository)
import: {centerline: ../../../../../shared/tracks/f1tenth/IMS/IMS_centerline.csv, scale: 1}
