#!/usr/bin/env bash
# The peer of issue 15's benchmark: Debian's Orfeo ToolBox (`apt-get install -y otb-bin`,
# otbcli_StereoFramework: epipolar grids, NCC block matching, mean fusion) on the scene and pairs
# of a finished `sat2dsm run`, on the run's grid, then both DSMs through `sat2dsm eval` against
# the truth. See ../shared/peers/OTB.md for the command's settings and its known failures.
#
#   bench/bench_otb.sh [--rpc corrected|original] [--threads 2] [--aoi-utm X0 Y0 X1 Y1] [--bin PATH]
#                      SCENE RUN_DIR OUT
#
# SCENE: the simulated scene (img_*.tif, truth_dsm.tif); RUN_DIR: the run's --out (pairs.json,
# report.json, rpc/); OUT: a new folder for OTB's inputs (symlinked images with an OSSIM .geom
# sidecar each, the only RPC form OTB 8.1 reads), its DSM, the time -v file and eval's JSON.
# --rpc corrected (default) gives OTB our run's bias-corrected, registered RPCs (rpc/<stem>.RPB;
# OTB has no bias correction of its own), original the scene's biased ones. Heights: the run's
# planned range. --aoi-utm: only that part of the run's grid (in the run's EPSG, on its cells;
# our DSM is cropped to it for the evaluation), for a peer too slow for the whole AOI. Not a
# test; run by hand (it runs at nice 10).
set -euo pipefail

bin=""
rpc=corrected
threads=2
aoi=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --rpc) rpc="$2"; shift 2 ;;
    --threads) threads="$2"; shift 2 ;;
    --aoi-utm) aoi="$2 $3 $4 $5"; shift 5 ;;
    --bin) bin="$(realpath "$2")"; shift 2 ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    *) break ;;
  esac
done
if [[ $# -ne 3 ]]; then
  echo "usage: $0 [--rpc corrected|original] [--threads N] [--aoi-utm X0 Y0 X1 Y1] [--bin PATH] SCENE RUN_DIR OUT" >&2
  exit 2
fi
scene="$(realpath "$1")"; run="$(realpath "$2")"; out="$3"
[[ -n "$bin" ]] || bin="$(realpath -m "$(dirname "$0")/../build/bin/sat2dsm")"
[[ -x "$bin" ]] || { echo "$0: no sat2dsm binary at $bin (build it, or pass --bin)" >&2; exit 1; }
command -v otbcli_StereoFramework >/dev/null ||
  { echo "$0: otbcli_StereoFramework is missing: apt-get install -y otb-bin" >&2; exit 1; }
for f in "$run/report.json" "$run/pairs.json" "$run/dsm.tif" "$scene/truth_dsm.tif"; do
  [[ -f "$f" ]] || { echo "$0: $f is missing (SCENE must be the scene, RUN_DIR a finished run)" >&2; exit 1; }
done
case "$rpc" in
  corrected) rpc_dir="$run/rpc" ;;
  original) rpc_dir="$scene" ;;
  *) echo "$0: --rpc $rpc: use corrected or original" >&2; exit 2 ;;
esac
rm -rf "$out"; mkdir -p "$out"; out="$(realpath "$out")"

# The used pairs, best first, as image stems "a b" per line.
jq -r '.views as $v | [.pairs[] | select(.used)] | sort_by(.rank)[] |
  "\($v[.view1].stem) \($v[.view2].stem)"' "$run/pairs.json" > "$out/pairs.txt"
[[ -s "$out/pairs.txt" ]] || { echo "$0: no used pair in $run/pairs.json" >&2; exit 1; }

# Images and their .geom sidecars (the .RPB's ten scalars and 80 coefficients; same 0-based
# pixel-centre convention as RPC00B).
stems=$(tr ' ' '\n' < "$out/pairs.txt" | sort -u)
for s in $stems; do
  ln -s "$scene/$s.tif" "$out/$s.tif"
  python3 - "$rpc_dir/$s.RPB" "$scene/$s.tif" "$out/$s.geom" <<'EOF'
import re, subprocess, sys
rpb, img, geom = sys.argv[1:]
text = open(rpb).read()
def scalar(k):
    return float(re.search(r"\b%s\s*=\s*([-+0-9.eE]+)" % k, text).group(1))
def coefs(k):
    body = re.search(r"\b%s\s*=\s*\(([^)]*)\)" % k, text).group(1)
    v = [float(x) for x in body.replace("\n", " ").split(",") if x.strip()]
    assert len(v) == 20, (k, len(v))
    return v
size = subprocess.run(["gdalinfo", img], capture_output=True, text=True, check=True).stdout
w, h = map(int, re.search(r"Size is (\d+), (\d+)", size).groups())
names = [("line_off", "lineOffset"), ("samp_off", "sampOffset"), ("lat_off", "latOffset"),
         ("long_off", "longOffset"), ("height_off", "heightOffset"), ("line_scale", "lineScale"),
         ("samp_scale", "sampScale"), ("lat_scale", "latScale"), ("long_scale", "longScale"),
         ("height_scale", "heightScale")]
with open(geom, "w") as f:
    f.write("type:  ossimRpcModel\npolynomial_format:  B\n")
    f.write("number_lines:  %d\nnumber_samples:  %d\n" % (h, w))
    f.write("bias_error:  0\nrand_error:  0\n")
    for g, r in names:
        f.write("%s:  %.17g\n" % (g, scalar(r)))
    for g, r in [("line_num_coeff", "lineNumCoef"), ("line_den_coeff", "lineDenCoef"),
                 ("samp_num_coeff", "sampNumCoef"), ("samp_den_coeff", "sampDenCoef")]:
        for i, v in enumerate(coefs(r)):
            f.write("%s_%02d:  %.17g\n" % (g, i, v))
EOF
done

# The run's grid and heights: OTB's ulx/uly are the first cell's centre (OTB.md).
r="$run/report.json"
read -r x0 y1 nx ny res epsg hmin hmax <<< "$(jq -r '.plan | [.aoi.xmin, .aoi.ymax, .grid.width,
  .grid.height, .grid.resolution_m, .aoi.epsg, .heights.min_m, .heights.max_m] | map(tostring) | join(" ")' "$r")"
ours="$run/dsm.tif"
km2=$(jq -r '.area_km2' "$r")
if [[ -n "$aoi" ]]; then
  read -r ax0 ay0 ax1 ay1 <<< "$aoi"
  x0=$ax0; y1=$ay1
  nx=$(echo "($ax1 - $ax0) / $res" | bc); ny=$(echo "($ay1 - $ay0) / $res" | bc)
  km2=$(echo "($ax1 - $ax0) * ($ay1 - $ay0) / 1000000" | bc -l)
  gdal_translate -q -projwin "$ax0" "$ay1" "$ax1" "$ay0" "$run/dsm.tif" "$out/ours_aoi.tif"
  ours="$out/ours_aoi.tif"
fi
href=$(echo "($hmin + $hmax) / 2" | bc -l)
il=""; co=""; i=0
declare -A index
for s in $stems; do index[$s]=$i; il="$il $out/$s.tif"; i=$((i + 1)); done
while read -r a b; do co="${co:+$co,}${index[$a]} ${index[$b]}"; done < "$out/pairs.txt"

uptime > "$out/uptime.txt"
# shellcheck disable=SC2086
ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS=$threads /usr/bin/time -v -o "$out/otb.time" \
  nice -n 10 otbcli_StereoFramework -input.il $il -input.co "$co" -elev.default "$href" \
  -stereorect.fwdgridstep 16 -stereorect.invgridssrate 10 -bm.metric ncc -bm.radius 3 \
  -bm.minhoffset "$(echo "$hmin - $href" | bc -l)" -bm.maxhoffset "$(echo "$hmax - $href" | bc -l)" \
  -postproc.bij 1 -postproc.med 1 -postproc.metrict 0.6 -output.res "$res" -output.nodata -32768 \
  -output.fusionmethod mean -output.mode user \
  -output.mode.user.ulx "$(echo "$x0 + $res / 2" | bc -l)" -output.mode.user.uly "$(echo "$y1 - $res / 2" | bc -l)" \
  -output.mode.user.sizex "$nx" -output.mode.user.sizey "$ny" \
  -output.mode.user.spacingx "$res" -output.mode.user.spacingy "-$res" \
  -map epsg -map.epsg.code "$epsg" -ram 1024 -output.out "$out/otb_dsm.tif" > "$out/otb.log" 2>&1 ||
  { echo "$0: otbcli_StereoFramework failed; see $out/otb.log and $out/otb.time" >&2; tail -5 "$out/otb.log" >&2; exit 1; }
uptime >> "$out/uptime.txt"

# OTB 8.1 writes the DSM without a CRS.
gdal_edit.py -a_srs "EPSG:$epsg" "$out/otb_dsm.tif"
"$bin" eval "$out/otb_dsm.tif" "$scene/truth_dsm.tif" --json "$out/eval_otb.json" > "$out/eval_otb.txt"
"$bin" eval "$ours" "$scene/truth_dsm.tif" --json "$out/eval_ours.json" > "$out/eval_ours.txt"

wall() { awk -F': ' '/Elapsed \(wall/ {n=split($2, a, ":"); w=0; for (i=1; i<=n; i++) w = w*60 + a[i]} END {printf "%.1f", w}' "$1"; }
cpu() { awk -F': ' '/User time/ {u=$2} /System time/ {s=$2} END {printf "%.1f", u+s}' "$1"; }
rss() { awk -F': ' '/Maximum resident/ {printf "%d", $2 / 1024}' "$1"; }
ow=$(wall "$out/otb.time"); oc=$(cpu "$out/otb.time")
ours_w=$(jq -r '.wall_seconds' "$r")
{
  echo "pairs: $(tr '\n' ',' < "$out/pairs.txt"); RPCs: $rpc; grid ${nx} x ${ny} at ${res} m, EPSG ${epsg}, heights [$hmin, $hmax] m"
  echo "load before / after OTB: $(tr '\n' '|' < "$out/uptime.txt" | sed 's/  */ /g')"
  echo "OTB over $(printf '%.4f' "$km2") km2: wall ${ow} s, CPU ${oc} s, peak RSS $(rss "$out/otb.time") MiB, $(echo "$km2 * 3600 / $ow" | bc -l | xargs printf '%.3f') km2/h (wall), $(echo "$km2 * 3600 / $oc" | bc -l | xargs printf '%.3f') km2 per CPU hour"
  echo "ours (report.json, whole run over $(jq -r '.area_km2 | . * 1000 | round / 1000' "$r") km2): wall $(printf '%.1f' "$ours_w") s, $(jq -r '.km2_per_hour | . * 100 | round / 100' "$r") km2/h (wall)"
  for who in otb ours; do
    echo "eval $who: $(jq -c '{rmse, nmad, median, completeness_1m, nodata_fraction}' "$out/eval_$who.json")"
  done
} | tee "$out/summary.txt"
