#!/usr/bin/env bash
# Installs what the project needs on a fresh machine, by package name only:
#   - a Python virtual environment in .venv with requirements.txt (interop peers, ONNX tooling);
#   - ONNX Runtime's shared library from the pinned onnxruntime wheel, copied to .local/onnxruntime/
#     (where `denkf` looks for it; see src/onnx/runtime.rs);
#   - the Debian tools the DDS tests use (iproute2 for the loopback network namespace, iptables
#     for the fault suite's packet loss there, libfuse2 for its slow disk, benches/slowfs.py);
#   - Foxglove's TypeScript MCAP/ROS 2 packages for the bag interop test
#     (scripts/setup-foxglove.sh: npm ci; needs Node.js 20+ and npm).
# Safe to run again: each step is skipped when already done.
#
#   scripts/setup.sh            the above
#   scripts/setup.sh --train    also requirements-train.txt (PyTorch and the CUDA libraries it
#                               loads, ~4.5 GB) into the same .venv: for training and the PyTorch
#                               column of benches/denkf_step_compare.py
#   scripts/setup.sh --ros      also ROS 2's rclpy (requirements-ros.txt, PyPI wheels) in .venv-ros
#                               and msgs/ built there with colcon (.ros/msgs/install): the rclpy
#                               peers of the tests
set -euo pipefail
cd "$(dirname "$0")/.."

train=0
ros=0
for arg in "$@"; do
  case "$arg" in
    --train) train=1 ;;
    --ros) ros=1 ;;
    *) echo "setup: unknown argument '$arg' (usage: scripts/setup.sh [--train] [--ros])" >&2; exit 2 ;;
  esac
done

need_apt=()
command -v ip >/dev/null 2>&1 || need_apt+=(iproute2)
command -v unshare >/dev/null 2>&1 || need_apt+=(util-linux)
command -v iptables >/dev/null 2>&1 || need_apt+=(iptables)
ldconfig -p | grep -q 'libfuse\.so\.2 ' || need_apt+=(libfuse2)
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "setup: apt-get install ${need_apt[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}"
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  python3 -m venv .venv
fi
touch .venv/COLCON_IGNORE  # not a ROS package to a colcon workspace holding this clone
stamp=.venv/.requirements.sha
want=$(sha256sum requirements.txt | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: pip install -r requirements.txt"
  .venv/bin/pip install -q --disable-pip-version-check -r requirements.txt
  echo "$want" > "$stamp"
fi

# Stops with a clear message when the disk holding the project has less than $1 GiB free for $2.
need_free_gib() {
  local free_kib
  free_kib=$(df -Pk . | awk 'NR == 2 { print $4 }')
  if [ "$free_kib" -lt $(( $1 * 1024 * 1024 )) ]; then
    echo "setup: $2 needs about $1 GiB free on the disk holding $(pwd);" \
         "only $(( free_kib / 1024 )) MiB are free" >&2
    exit 1
  fi
}

if [ "$train" = 1 ]; then
  train_stamp=.venv/.requirements-train.sha
  train_want=$(sha256sum requirements-train.txt | cut -d' ' -f1)
  if [ "$(cat "$train_stamp" 2>/dev/null)" != "$train_want" ]; then
    # requirements-train.txt pins torch's whole dependency closure (less triton): --no-deps.
    # One wheel per pip call and no wheel cache: pip keeps every download of a call until the
    # call ends, so at most one wheel (the largest, torch's, 0.54 GB) sits beside the installed
    # copy; the ~3 GB of downloads in one call would need them all there at once.
    need_free_gib 6 "PyTorch (~4.5 GB installed, one wheel of up to 0.54 GB downloaded at a time)"
    echo "setup: pip install -r requirements-train.txt (PyTorch: ~3 GB, a few minutes)"
    sed -e 's/#.*//' -e 's/[[:space:]]//g' requirements-train.txt | grep -v '^$' |
      while read -r requirement; do
        .venv/bin/pip install -q --disable-pip-version-check --no-cache-dir --no-deps "$requirement"
      done
    # Every requirement met but the one left out on purpose.
    missing=$(.venv/bin/pip check --disable-pip-version-check | grep -v -e '^No broken' -e ' triton' || true)
    if [ -n "$missing" ]; then
      echo "$missing" >&2
      echo "setup: requirements-train.txt lacks a dependency (above): add its pin" >&2
      exit 1
    fi
    echo "$train_want" > "$train_stamp"
  fi
fi

lib=$(.venv/bin/python -c 'import onnxruntime, os, glob; d = os.path.join(os.path.dirname(onnxruntime.__file__), "capi"); print(sorted(glob.glob(os.path.join(d, "libonnxruntime.so.*")))[-1])')
mkdir -p .local/onnxruntime
if [ ! -e ".local/onnxruntime/$(basename "$lib")" ]; then
  echo "setup: ONNX Runtime library -> .local/onnxruntime/"
  rm -f .local/onnxruntime/libonnxruntime.so*
  cp "$lib" .local/onnxruntime/
fi
if [ "$ros" = 1 ]; then
  scripts/setup-ros.sh
fi
# Foxglove's TypeScript MCAP stack for the bag interop test (npm; needs Node.js 20+).
scripts/setup-foxglove.sh
echo "setup: done (python: .venv, ONNX Runtime: .local/onnxruntime/$(basename "$lib"))"
