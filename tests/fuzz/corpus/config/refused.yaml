pairs:
  count: five
  angle_range: [1, 2, 3]
fusion: {gamma: 2, method: mean}
aoi: {utm: [1, 2, 3]}
keep_pair_dsms: 3
