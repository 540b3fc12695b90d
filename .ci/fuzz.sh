#!/usr/bin/env bash
# libFuzzer run of the RPC readers and the config loader (tests/fuzz/): builds only the core library
# and the fuzz targets with clang (-fsanitize=fuzzer,address,undefined) in build-fuzz/, runs each
# target for FUZZ_SECONDS (default 20) from the seed corpus and the kept regressions, and fails on
# the first crash, sanitizer report or leak (the input is left in build-fuzz/artifacts/<name>/: fix
# the parser, then keep the input under tests/fuzz/regressions/<name>/). Target fuzz_rpc_<format>
# reads tests/fuzz/corpus/<format>/, fuzz_config reads tests/fuzz/corpus/config/ and configs/run/.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds=${FUZZ_SECONDS:-20}
targets=(rpc_rpb rpc_rpc_txt rpc_geom rpc_xml rpc_json rpc_nitf config)
if ! command -v clang++ >/dev/null; then
  echo "fuzz: clang++ not found; run .ci/install-deps.sh (clang, libclang-rt-14-dev)" >&2
  exit 1
fi

start=$(date +%s)
cmake -S . -B build-fuzz -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++ \
  -DSAT2DSM_FUZZ=ON -DSAT2DSM_BUILD_TESTS=OFF -DSAT2DSM_BUILD_BENCH=OFF >/dev/null
cmake --build build-fuzz --target "${targets[@]/#/fuzz_}" -j"${FUZZ_JOBS:-2}" >build-fuzz/build.log 2>&1 ||
  { tail -40 build-fuzz/build.log >&2; echo "fuzz: build failed (build-fuzz/build.log)" >&2; exit 1; }
built=$(date +%s)
echo "fuzz: built ${#targets[@]} targets in $((built - start)) s"

total=0
for t in "${targets[@]}"; do
  f=${t#rpc_}  # the corpus folder: the RPC format, or config
  work=build-fuzz/corpus/$f artifacts=build-fuzz/artifacts/$f log=build-fuzz/fuzz_$f.log
  mkdir -p "$work" "$artifacts"
  dirs=("$work" "tests/fuzz/corpus/$f")  # libFuzzer adds new inputs to the first folder only
  [ -d "tests/fuzz/regressions/$f" ] && dirs+=("tests/fuzz/regressions/$f")
  opts=()
  if [ "$t" = config ]; then  # the run defaults seed it too; YAML tokens and key names as a dictionary
    dirs+=(configs/run)
    opts+=(-dict=tests/fuzz/config.dict)
  fi
  if ! "build-fuzz/bin/fuzz_$t" -max_total_time="$seconds" -print_final_stats=1 "${opts[@]}" \
      -artifact_prefix="$artifacts/" "${dirs[@]}" >"$log" 2>&1; then
    grep -m1 -B2 -A30 "ERROR: \|runtime error\|deadly signal" "$log" >&2 || tail -40 "$log" >&2
    echo "fuzz: fuzz_$t FAILED; input in $artifacts/ (full log $log)" >&2
    exit 1
  fi
  execs=$(awk '/stat::number_of_executed_units/ {print $2}' "$log")
  total=$((total + execs))
  echo "fuzz: fuzz_$t: $execs inputs in $seconds s, $(ls "$work" | wc -l) inputs kept in $work, no crash"
done
echo "fuzz: ${#targets[@]} targets, $total inputs, no crash; $(($(date +%s) - start)) s in all"
