#!/usr/bin/env bash
# The colcon workspace a ROS 2 user builds, and a check of what it installs. The workspace
# (.ros/ws) holds this clone and its message package side by side in src/, as the README's
# workspace does (colcon does not look for packages inside a package, so msgs/ is linked
# beside the clone); one `colcon build` builds tensegrity_denkf_msgs (ament_cmake) and the node
# tensegrity_denkf (ament_cargo: colcon-ros-cargo and cargo-ament-build), against ROS 2's PyPI
# wheels in .venv-ros (`scripts/setup.sh --ros` first).
#
# Checked after `source install/setup.bash`, from a directory outside the workspace:
#   - ament's index lists both packages (`ros2 run` and `ros2 pkg prefix` read it);
#   - lib/tensegrity_denkf/denkf runs (where `ros2 run tensegrity_denkf denkf` looks);
#   - it replays the installed demo bag with the installed params, which find the installed
#     models (share/tensegrity_denkf/{launch_configs,models,bags}; the default rate-band set's
#     band at the params' rate), and prints its accuracy;
#   - the installed message package imports in rclpy's Python.
#
#   scripts/colcon-build.sh [--release]    (--release: `colcon build --cargo-args --release`)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
venv=$root/.venv-ros
cargo_args=()
for arg in "$@"; do
  case "$arg" in
    --release) cargo_args=(--cargo-args --release) ;;
    *) echo "colcon-build: unknown argument '$arg' (usage: scripts/colcon-build.sh [--release])" >&2; exit 2 ;;
  esac
done
if [ ! -x "$venv/bin/colcon" ]; then
  echo "colcon-build: no colcon in .venv-ros: run scripts/setup.sh --ros first" >&2
  exit 1
fi

ws=$root/.ros/ws
mkdir -p "$ws/src"
ln -sfn "$root" "$ws/src/tensegrity-denkf"
ln -sfn "$root/msgs/tensegrity_denkf_msgs" "$ws/src/tensegrity_denkf_msgs"
cd "$ws"
log=$ws/colcon.log
echo "colcon-build: colcon build${cargo_args[*]:+ ${cargo_args[*]}} in $ws (tensegrity_denkf_msgs, tensegrity_denkf)"
if ! PATH="$venv/bin:$PATH" AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv" \
    "$venv/bin/colcon" build "${cargo_args[@]}" --event-handlers console_direct- >"$log" 2>&1; then
  tail -40 "$log" >&2
  echo "colcon-build: colcon build failed (whole log: $log)" >&2
  exit 1
fi

# The checks, as a user would make them: the workspace sourced, from elsewhere.
check=$(mktemp -d)
trap 'rm -rf "$check"' EXIT
cd "$check"
set +u  # colcon's setup scripts read unset variables
# shellcheck disable=SC1091
source "$ws/install/setup.bash"
set -u
fail() { echo "colcon-build: $*" >&2; exit 1; }
prefix=$("$venv/bin/python" -c 'from ament_index_python.packages import get_package_prefix as p; print(p("tensegrity_denkf"))') \
  || fail "tensegrity_denkf is not in ament's index (AMENT_PREFIX_PATH=$AMENT_PREFIX_PATH)"
share=$("$venv/bin/python" -c 'from ament_index_python.packages import get_package_share_directory as s; print(s("tensegrity_denkf"))')
"$venv/bin/python" -c 'from ament_index_python.packages import get_package_prefix as p; p("tensegrity_denkf_msgs")' \
  || fail "tensegrity_denkf_msgs is not in ament's index"
exe=$prefix/lib/tensegrity_denkf/denkf
[ -x "$exe" ] || fail "no $exe"
for d in launch_configs/arm_default.yaml models/denkf-pe-te-bands/bands.json bags/demo_30hz.mcap package.xml; do
  [ -e "$share/$d" ] || fail "not installed: $share/$d"
done
"$exe" --version
out=$("$exe" replay "$share/bags/demo_30hz.mcap" --params-file "$share/launch_configs/arm_default.yaml" 2>&1) \
  || { echo "$out" >&2; fail "the installed denkf could not replay the installed bag"; }
# The default is a rate-band set: the replay names the installed band's model it loaded.
echo "$out" | grep -E "^models: .*\($share/models/[^)]*\), the .* band of " \
  || { echo "$out" >&2; fail "the installed replay did not load a band of the installed set"; }
echo "$out" | grep -E '^accuracy' || { echo "$out" >&2; fail "no accuracy line from the installed replay"; }
"$venv/bin/python" -c 'from tensegrity_denkf_msgs.msg import VirtualForce; assert "contact_score" in VirtualForce.get_fields_and_field_types()' \
  || fail "tensegrity_denkf_msgs does not import from the workspace"
echo "colcon-build: ok (installed: $exe, $share)"
