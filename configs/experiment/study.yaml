# The seed's study (Table 1 / Figure 5) of the README's simulated scene: make it with
#   sat2dsm simulate --preset tiny --size-m 200 --seed 2 --out out/demo
images: [out/demo/img_01.tif, out/demo/img_02.tif, out/demo/img_03.tif, out/demo/img_04.tif]
out: out/demo/study
resolution: 0.5
lidar_sample: out/demo/truth_sample.tif
truth: out/demo/truth_dsm.tif
experiment:
  k: [1, 2]
  fusions: [median, adaptive]
  selections: [learned, heuristic]
