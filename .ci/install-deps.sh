#!/usr/bin/env bash
# Idempotent set-up for sat2dsm on Debian 12: installs the build tools and libraries that are
# missing and does nothing when everything is already there. Run as root (or with sudo).
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config ccache
  libgdal-dev gdal-bin libeigen3-dev libopencv-dev libtbb-dev libceres-dev liblz4-dev
  libgtest-dev libgmock-dev libbenchmark-dev nlohmann-json3-dev libcli11-dev
  libspdlog-dev libfmt-dev libyaml-cpp-dev
  clang libclang-rt-14-dev  # .ci/fuzz.sh: clang++ and its libFuzzer / ASan / UBSan runtimes
  chromium  # tests/apps/run_cli_test.cc renders report.html headless (skipped without it)
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
