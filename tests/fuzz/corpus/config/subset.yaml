images: [a.tif, "b c.tif"]
out: "out dir"
band: 2
aoi:
  utm: [500000, 4000000, 500200, 4000200.5]
  epsg: 32631
resolution: 0.5
pairs: {count: 3, angle_range: [5, 40], min_aoi_overlap: 0.25, ranking: learned}
fusion:
  method: median
  gamma: 0.75
engine:
  on_tile_error: nodata
keep_pair_dsms: true
progress: false
