--- !!map
images: &imgs [a.tif, b.tif]
out: &o !!str 0x10
aoi: {utm: *imgs}
resolution: .inf
band: 0x2
pairs: {count: ~, ranking: |
    learned
  }
