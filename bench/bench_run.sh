#!/usr/bin/env bash
# End-to-end benchmark of `sat2dsm run` (issue 15, "Benchmark"): one run on a simulated scene at
# 0.5 m, 5 pairs, 2 threads, orientation included, with the whole-process wall / CPU seconds and
# peak RSS from /usr/bin/time -v, the resident set sampled every 0.5 s (so the peak can be put in
# a phase), the load average before and after, and a summary of report.json.
#
#   bench/bench_run.sh [--render SIZE_M SEED] [--budget 4G] [--pairs 5] [--bin PATH]
#                      [--summarize] SCENE OUT [-- extra run flags]
#
# --render simulates the region1 preset at SIZE_M metres into SCENE first (timed the same way;
# skipped when SCENE/scene.json exists). OUT is the run's --out folder; beside it OUT.time
# (time -v), OUT.rss.tsv (seconds since start, RSS KiB, process CPU seconds), OUT.log (stderr, each line prefixed with
# the seconds since start), OUT.summary.txt (what this script prints; --summarize prints it again
# from those files without running). Not a test: run by hand, on a quiet machine.
set -euo pipefail

bin=""
budget=4G
pairs=5
render_size=""
render_seed=1
summarize_only=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --render) render_size="$2"; render_seed="$3"; shift 3 ;;
    --budget) budget="$2"; shift 2 ;;
    --pairs) pairs="$2"; shift 2 ;;
    --bin) bin="$(realpath "$2")"; shift 2 ;;
    --summarize) summarize_only=1; shift ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) break ;;
  esac
done
if [[ $# -lt 2 ]]; then
  echo "usage: $0 [--render SIZE_M SEED] [--budget 4G] [--pairs K] [--bin PATH] [--summarize] SCENE OUT [-- run flags]" >&2
  exit 2
fi
scene="$1"; out="$2"; shift 2
[[ "${1:-}" == "--" ]] && shift
for tool in /usr/bin/time jq; do
  command -v "$tool" >/dev/null || { echo "$0: $tool is missing (apt-get install time jq)" >&2; exit 1; }
done
[[ -n "$bin" ]] || bin="$(realpath -m "$(dirname "$0")/../build/bin/sat2dsm")"
[[ -x "$bin" ]] || { echo "$0: no sat2dsm binary at $bin (build it, or pass --bin)" >&2; exit 1; }

# Seconds since $1 (microseconds since the epoch, as ${EPOCHREALTIME/./} gives them), to 0.1 s,
# into the variable named $2. Bash builtins only: the sampler below must not fork (see measure).
since() {
  local d=$(( ${EPOCHREALTIME/./} - $1 ))
  printf -v "$2" '%d.%d' $(( d / 1000000 )) $(( d % 1000000 / 100000 ))
}

# Runs "$@" under time -v, sampling its RSS; $1 = file prefix for .time/.rss.tsv/.log. The
# sampler and the log's time stamps use bash builtins (EPOCHREALTIME, read from /proc) and fork
# only `sleep`: the first version forked date, bc, pgrep and awk (and their subshells) about 35
# times a second and ran the engine at nice 10 beneath them, which cost the measured run about
# 10% of its wall time on the 2-core machine (bench/RESULTS.md, stop 34).
measure() {
  local prefix="$1"; shift
  local t0=${EPOCHREALTIME/./}
  uptime > "$prefix.uptime"
  ( /usr/bin/time -v -o "$prefix.time" "$@" 2>&1 >/dev/null |
      while IFS= read -r line; do
        since "$t0" s
        printf '%7s %s\n' "$s" "$line"
      done > "$prefix.log" ) &
  local job=$!
  : > "$prefix.rss.tsv"
  # The measured process: the child of this job's time -v, looked up once.
  local hz tp="" pid=""
  hz=$(getconf CLK_TCK)
  while kill -0 "$job" 2>/dev/null && [[ -z "$pid" ]]; do
    tp=$(pgrep -P "$job" -x time | head -1 || true)
    [[ -n "$tp" ]] && pid=$(pgrep -P "$tp" | head -1 || true)
    [[ -n "$pid" ]] || sleep 0.1
  done
  local key kb rest stat s ticks
  while [[ -n "$pid" ]] && kill -0 "$job" 2>/dev/null; do
    kb=""
    while read -r key kb rest; do [[ $key == VmRSS: ]] && break; kb=""; done \
      < "/proc/$pid/status" 2>/dev/null || true
    read -r -a stat < "/proc/$pid/stat" 2>/dev/null || stat=()
    if [[ -n "$kb" && ${#stat[@]} -gt 14 ]]; then
      ticks=$(( (stat[13] + stat[14]) * 100 / hz ))
      since "$t0" s
      printf '%s\t%s\t%d.%02d\n' "$s" "$kb" $(( ticks / 100 )) $(( ticks % 100 )) >> "$prefix.rss.tsv"
    fi
    sleep 0.5
  done
  wait "$job" || true
  uptime >> "$prefix.uptime"
  local rc; rc=$(awk -F': ' '/Exit status/ {print $2}' "$prefix.time")
  [[ "$rc" == "0" ]] || { echo "$0: $* exited $rc; see $prefix.log" >&2; tail -5 "$prefix.log" >&2; exit 1; }
}

# "wall_s cpu_s user_s sys_s maxrss_kib" from a time -v file.
time_fields() {
  awk -F': ' '/User time/ {u=$2} /System time/ {s=$2} /Maximum resident/ {m=$2}
    /Elapsed \(wall/ {n=split($2, a, ":"); w=0; for (i=1; i<=n; i++) w = w*60 + a[i]}
    END {printf "%.1f %.1f %.1f %.1f %d\n", w, u+s, u, s, m}' "$1"
}

if [[ -n "$render_size" && ! -f "$scene/scene.json" ]]; then
  mkdir -p "$(dirname "$scene")"
  measure "$scene.render" "$bin" simulate --preset region1 --size-m "$render_size" \
    --seed "$render_seed" --threads 2 --out "$scene"
  read -r w c u s m < <(time_fields "$scene.render.time")
  echo "render region1 ${render_size} m seed ${render_seed}: wall ${w} s, CPU ${c} s (user ${u}, sys ${s}), peak RSS $((m / 1024)) MiB; load $(tr '\n' ' ' < "$scene.render.uptime" | sed 's/  */ /g')"
fi

if [[ $summarize_only == 0 ]]; then
rm -rf "$out"
mkdir -p "$(dirname "$out")"
measure "$out" "$bin" run "$scene"/img_*.tif --out "$out" --resolution 0.5 --pairs "$pairs" \
  --threads 2 --memory-budget "$budget" --lidar-sample "$scene/truth_sample.tif" \
  --truth "$scene/truth_dsm.tif" --no-progress "$@"
fi

read -r w c u s m < <(time_fields "$out.time")
r="$out/report.json"
{
  echo "scene $scene, budget $budget, $(jq -r '.images | length' "$r") images, pairs $(jq -r '.views as $v | [.pairs[] | select(.used)] | sort_by(.rank) |
  map("\($v[.view1].stem)-\($v[.view2].stem)") | join(" ")' "$out/pairs.json")"
  echo "load before / after: $(tr '\n' '|' < "$out.uptime" | sed 's/  */ /g')"
  jq -r '"AOI \(.area_km2 | . * 1000 | round / 1000) km2, grid \(.plan.grid.width) x \(.plan.grid.height), heights \(.plan.heights.min_m | round)..\(.plan.heights.max_m | round) m, run wall \(.wall_seconds | . * 10 | round / 10) s, \(.km2_per_hour | . * 10 | round / 10) km2/h"' "$r"
  echo "process: wall ${w} s, CPU ${c} s (user ${u}, sys ${s}), CPU/wall $(echo "scale=2; $c / $w" | bc), peak RSS $((m / 1024)) MiB (time -v)"
  echo "km2 per CPU hour: $(jq -r '.area_km2' "$r" | awk -v c="$c" '{printf "%.1f", $1 * 3600 / c}')"
  echo "phases (wall s): $(jq -r '.phase_wall_seconds | to_entries | map("\(.key) \(.value | . * 10 | round / 10)") | join(", ")' "$r")"
  echo "graph nodes (CPU s): $(jq -r '.engine.stage_seconds | to_entries | map("\(.key) \(.value | . * 10 | round / 10)") | join(", ")' "$r")"
  echo "pair steps (CPU s): $(jq -r '.pair_step_cpu_seconds | to_entries | map("\(.key) \(.value | . * 10 | round / 10)") | join(", ")' "$r")"
  echo "orientation: $(jq -r '.orientation | "\(.pairs_matched) pairs matched, tie points \(.tie_point_seconds | . * 10 | round / 10) s, adjustment \(.adjustment_seconds | . * 10 | round / 10) s"' "$r")"
  echo "memory plan: $(jq -r '.engine.memory | to_entries | map("\(.key) \(.value)") | join(", ")' "$r")"
  echo "accuracy: $(jq -c '.accuracy | {rmse, nmad, completeness_1m}' "$r" 2>/dev/null)"
  # The RSS peak and the log line last printed before it (the phase it fell in).
  read -r pt pk _ < <(sort -t$'\t' -k2,2n "$out.rss.tsv" | tail -1)
  echo "sampled RSS peak $((pk / 1024)) MiB at ${pt} s, after: $(awk -v t="$pt" '$1 <= t' "$out.log" | tail -1 | cut -c1-160)"
} | tee "$out.summary.txt"
