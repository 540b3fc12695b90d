#!/usr/bin/env bash
# By hand, not in CI (hours of CPU on 2 cores: bench/RESULTS.md, "sanitizers (issue 17)"): every
# test of the chosen labels under AddressSanitizer + UBSan (`asan` preset, build-asan/) and
# ThreadSanitizer (`tsan` preset, build-tsan/), with the presets' suppressions (.ci/ubsan.supp,
# .ci/tsan.supp) and timeouts. Fails on the first preset with a failing test; a sanitizer report
# in a test fails it (UBSan is fatal; tests/test_support.h's RunCli checks the CLI's output).
#   PRESETS="asan tsan" (default)   LABELS="core|tiling|stages|cli" (default)   JOBS=2 (default)
set -euo pipefail
cd "$(dirname "$0")/.."

presets=${PRESETS:-asan tsan}
labels=${LABELS:-core|tiling|stages|cli}
jobs=${JOBS:-2}
for preset in $presets; do
  start=$(date +%s)
  cmake --preset "$preset" -DSAT2DSM_BUILD_BENCH=OFF >/dev/null
  nice -n 15 cmake --build --preset "$preset" -j"$jobs"
  built=$(date +%s)
  nice -n 15 ctest --preset "$preset" -j"$jobs" -L "^($labels)$"
  echo "sanitizers: $preset: built in $((built - start)) s, tests ($labels) in $(($(date +%s) - built)) s"
done
