#!/usr/bin/env bash
# A WorldView-size pair from a simulated scene (issue 15's full-scale benchmark): views A and B of
# SCENE upsampled by FACTOR (bilinear, gdal_translate -outsize, both views alike so that the pair
# keeps its GSD ratio), each RPC's line and sample offsets and scales adjusted to the new grid. RPC line/sample are pixel-centre based (GDAL
# pixel = RPC + 0.5), so with factors fx, fy: SAMP_OFF' = fx SAMP_OFF + (fx - 1) / 2,
# SAMP_SCALE' = fx SAMP_SCALE, and the same for lines. The IMD sidecars are copied (angles, date).
#   bench/make_upsampled_pair.sh SCENE A B FACTOR OUT    e.g. SCENE img_11 img_12 5.4 /work/wv40k
set -euo pipefail
scene=$1 a=$2 b=$3 factor=$4 out=$5
mkdir -p "$out"
for v in "$a" "$b"; do
  read -r w h < <(gdalinfo "$scene/$v.tif" | awk '/^Size is/ {gsub(",", ""); print $3, $4}')
  nw=$(awk -v f="$factor" -v n="$w" 'BEGIN { printf "%d", f * n + 0.5 }')
  nh=$(awk -v f="$factor" -v n="$h" 'BEGIN { printf "%d", f * n + 0.5 }')
  fx=$(awk -v a="$nw" -v b="$w" 'BEGIN { printf "%.12f", a / b }')
  fy=$(awk -v a="$nh" -v b="$h" 'BEGIN { printf "%.12f", a / b }')
  gdal_translate -q -of GTiff -outsize "$nw" "$nh" -r bilinear -co TILED=YES -co BLOCKXSIZE=256 \
    -co BLOCKYSIZE=256 -co COMPRESS=DEFLATE -co BIGTIFF=YES --config GDAL_NUM_THREADS 2 \
    "$scene/$v.tif" "$out/$v.tif"
  rm -f "$out/$v.tif.aux.xml"
  # gdal_translate embeds the RPC scaled as if it were corner based: drop it, the .RPB below is it.
  gdal_edit.py -unsetrpc "$out/$v.tif"
  awk -v fx="$fx" -v fy="$fy" '
    function adj(line, f, shift,   p, v) {
      p = index(line, "="); v = substr(line, p + 1); sub(/;.*/, "", v)
      return sprintf("%s= %.12f;", substr(line, 1, p - 1), v * f + shift)
    }
    /^\tlineOffset/ { print adj($0, fy, (fy - 1) / 2); next }
    /^\tsampOffset/ { print adj($0, fx, (fx - 1) / 2); next }
    /^\tlineScale/  { print adj($0, fy, 0); next }
    /^\tsampScale/  { print adj($0, fx, 0); next }
    { print }' "$scene/$v.RPB" > "$out/$v.RPB"
  cp "$scene/$v.IMD" "$out/$v.IMD"
  echo "$v: ${w}x$h -> ${nw}x$nh (x$fx, y$fy)"
done
