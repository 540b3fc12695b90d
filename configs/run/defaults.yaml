# input images with RPCs (the command line's IMAGE... replace them)
images: []
# output folder
out: ""
# band matched in every image: 0 = the luminance (0.299 R + 0.587 G + 0.114 B of 3+ bands), or a 1-based band
band: 0
aoi:
  # xmin ymin xmax ymax in metres of aoi.epsg (empty: the images' common footprint)
  utm: []
  # lon_min lat_min lon_max lat_max in degrees (instead of aoi.utm)
  lonlat: []
  # EPSG code of the output grid (0: the UTM zone of the AOI)
  epsg: 0
# metres per output cell (0: the images' median GSD)
resolution: 0
pairs:
  # K: pairs fused
  count: 5
  # intersection angle filter, degrees (the seed's 10 30)
  angle_range: [10, 30]
  # fraction of the AOI a pair must cover (0..1)
  min_aoi_overlap: 0.5
  # heuristic or learned (by each pair's DSM against the LiDAR sample); empty: learned when a sample is given
  ranking: ""
  # candidates (best by the heuristic) scored on the sample by the learned ranking
  ranked_candidates: 8
  # at least this many of the heuristic's best candidates are tied by the orientation (0: pairs.count, or pairs.ranked_candidates with the learned ranking)
  oriented_candidates: 0
registration:
  # the best pairs whose sample DSMs are fused for the registration to the LiDAR sample (or to the reference DSM)
  pairs: 5
  # reference DSM: the DSM registration's window, the centred square of this side of the reference's overlap with the AOI, metres
  window_m: 400
fusion:
  # adaptive (the seed's eqs. 2-3) or median
  method: "adaptive"
  # adaptive window half side, cells
  radius: 3
  # spatial sigma of eq. 2, cells
  sigma_s: 4
  # intensity sigma of eq. 2, grey levels (0..255)
  sigma_c: 12
  # weight threshold of eq. 3 (0..1)
  gamma: 0.5
  # heights a cell needs (1..K)
  min_count: 1
  # adaptive: where a cell has 2+ heights of its own, its window's heights farther than this from their median are left out, metres (0: off, the seed's window)
  height_guard_m: 0
  # hole fill of the fusion node, cells (0: off; filled cells have count 0); holes and steps are the per-cell median's, heights the fusion's
  fill_radius: 3
  # the fill interpolates only between sides this close, metres (0: across steps too)
  fill_max_step_m: 1
  # a cell this far above the lowest median height within fusion.raised_radius needs fusion.raised_min_count pair heights, or it is no data, metres (0: off)
  raised_step_m: 2
  # see fusion.raised_step_m, cells
  raised_radius: 2
  # see fusion.raised_step_m, heights
  raised_min_count: 2
  # adaptive: where the median surface spans more than this within fusion.step_guard_radius, the cell's own median, metres (0: off, the seed's window)
  step_guard_m: 5
  # see fusion.step_guard_m, cells
  step_guard_radius: 2
  # adaptive: the guide smoothed by a Gaussian of this sigma before eq. 2, cells (0: off)
  guide_sigma: 3
# small LiDAR DSM: learned ranking and registration
lidar_sample: ""
# reference DSM the DSMs are registered to over registration.window_m (a coarse one: the tie points)
reference_dsm: ""
# truth DSM: the accuracy goes into report.json and the last line
truth: ""
heights:
  # HMIN HMAX metres (empty: from the tie points)
  range: []
  # tie point heights' robust range: this percentile and 100 minus it
  percentile: 1
  # metres added on both sides
  margin_m: 15
  # fraction of the tie points' span added on both sides
  margin_fraction: 0.2
orientation:
  # tie point detector
  feature: "sift"
  # RPC bias model
  model: "shift"
  # tie point windows per side of each pair's overlap (at most windows x windows)
  windows: 4
  # tie point windows per side of the pairs that only tie a view to the block, not candidates (at most orientation.windows; 0: orientation.windows; a pair with too few tie points is matched again with orientation.windows)
  tie_windows: 2
  # features detected per tie point window and image
  max_features: 2000
  # tie point features detected on windows reduced by this factor (1 or 2), mapped back to full-resolution pixels
  detect_downsample: 1
  # matches of different pairs this close in a shared view become one multi-view track (pixels; 0: pairwise)
  track_merge_px: 1
matching:
  # SGM paths: 4, 8 or 16
  sgm_paths: 8
  # sub-pixel disparity from the winner's aggregated cost and its neighbours: equiangular (the symmetric V) or parabola
  subpixel_fit: "equiangular"
  # census window width, epipolar pixels (odd; width x height at most 65)
  census_width: 9
  # census window height, epipolar pixels (odd)
  census_height: 7
  # visibility test tolerance, metres (0: off)
  visibility_tolerance_m: 1
  # SGM peak-ratio threshold 0..1 (0: off)
  min_confidence: 0.45
  # left-right check tolerance, pixels (-1: no check)
  lr_max_diff: 1
  # matching.min_confidence applies only this close to a disparity step, epipolar pixels (0: everywhere)
  confidence_radius_px: 4
  # disparities this close to a step down of more than 2 m are dropped, epipolar pixels (0: off)
  edge_band_px: 0
  # matching.edge_band_px on both sides of a step (false: the occluded side only)
  edge_both_sides: false
  # largest disparity blob removed as a speckle, epipolar pixels (0: off)
  speckle_window: 100
  # SGM penalty of a 1-pixel disparity change, census bits
  p1: 10
  # SGM penalty of a larger jump, census bits
  p2: 120
  # points spreading more than this in a cell take their upper quantile (0: median)
  cell_spread_m: 2
engine:
  # worker threads (0: all cores)
  threads: 0
  # memory budget, e.g. 4G or 512M
  memory_budget: "4G"
  # output tile side, cells (halved down to 128 when the memory budget needs it)
  tile_size: 512
  # stop (the run fails naming the tile) or nodata (the tile is written as NaN, listed in report.json, and retried by a resume)
  on_tile_error: "stop"
  # continue an interrupted run in the same folder: its finished dense and orthophoto tiles are kept; refused when the settings differ
  resume: false
# also write each pair's DSM to DIR/pairs/
keep_pair_dsms: false
# progress bar (terminal) or progress log lines
progress: true
