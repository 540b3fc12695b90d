aoi:
  lonlat: [10.5, 45, .inf, 45.1]
#set pairs.angle_range=[10, .nan]
