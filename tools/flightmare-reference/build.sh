#!/usr/bin/env bash
# Builds the Flightmare reference driver and writes the trajectories quadtrack's simulator tests
# compare against (shared/sim/testdata/flightmare/).
#
#   tools/flightmare-reference/build.sh [FLIGHTMARE_DIR]
#
# FLIGHTMARE_DIR is a checkout of uzh-rpg/flightmare at the commit below (branch dev/version_22,
# the version the paper trained with); without it the script clones one into a temporary folder.
# Needs a C++17 compiler and Debian's Eigen, yaml-cpp and OpenCV core headers:
#   apt-get install g++ libeigen3-dev libyaml-cpp-dev libopencv-core-dev
# Flightmare's camera header also includes OpenCV's GUI header, which none of the compiled code
# uses; an empty stand-in under the build folder keeps its ~200 GUI packages off the machine.
# Nothing here runs at test time: the CSV files it writes are committed.
set -euo pipefail

COMMIT=95ff062ed1700282fe2d042f53ebd4cbdcab2daa
HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
OUT="$ROOT/shared/sim/testdata/flightmare"
BUILD="$(mktemp -d)"
trap 'rm -rf "$BUILD"' EXIT

SRC="${1:-}"
if [[ -z "$SRC" ]]; then
  SRC="$BUILD/flightmare"
  git clone --quiet --branch dev/version_22 https://github.com/uzh-rpg/flightmare "$SRC"
fi
if [[ -d "$SRC/.git" || -f "$SRC/.git" ]]; then
  have="$(git -C "$SRC" rev-parse HEAD)"
  if [[ "$have" != "$COMMIT" ]]; then
    echo "warning: $SRC is at $have, the data were made from $COMMIT" >&2
  fi
fi
LIB="$SRC/flightlib"

mkdir -p "$BUILD/include/opencv2/highgui"
echo '// Empty stand-in: the reference driver uses no OpenCV GUI function.' \
  > "$BUILD/include/opencv2/highgui/highgui.hpp"

SOURCES=(
  common/command.cpp common/integrator_base.cpp common/integrator_rk4.cpp common/logger.cpp
  common/math.cpp common/quad_state.cpp common/utils.cpp
  controller/lowlevel_controller_base.cpp controller/lowlevel_controller_simple.cpp
  dynamics/dynamics_base.cpp dynamics/quadrotor_dynamics.cpp
  objects/object_base.cpp objects/quadrotor.cpp
  sensors/imu.cpp sensors/sensor_base.cpp
)
# Flightmare's own release flags (flightlib/CMakeLists.txt: -O2, no fast math).
CXXFLAGS=(-std=c++17 -O2 -DNDEBUG -w -I"$LIB/include" -I/usr/include/eigen3
  -I/usr/include/opencv4 -I"$BUILD/include")
for src in "${SOURCES[@]}"; do
  g++ "${CXXFLAGS[@]}" -c "$LIB/src/$src" -o "$BUILD/$(echo "$src" | tr / _).o"
done
g++ "${CXXFLAGS[@]}" -c "$HERE/driver.cpp" -o "$BUILD/driver.o"
g++ "$BUILD"/*.o -lyaml-cpp -o "$BUILD/driver"

mkdir -p "$OUT"
rm -f "$OUT"/*.csv
"$BUILD/driver" "$SRC/flightpy/configs/vision/config.yaml" "$OUT"
echo "wrote $(ls "$OUT"/*.csv | wc -l) trajectories to $OUT (Flightmare $COMMIT)"
