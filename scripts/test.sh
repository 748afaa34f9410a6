#!/usr/bin/env bash
# The whole test suite, as CI runs it: set-up, formatting, lints, then every test.
# Tests that start DDS participants run inside scripts/loopback-netns (loopback only); where no
# network namespace can be made, with localhost-only discovery on their own ROS_DOMAIN_IDs.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

scripts/setup.sh --train --ros

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy --all-targets -- -D warnings"
cargo clippy --quiet --all-targets -- -D warnings

netns="$root/scripts/loopback-netns"
if "$netns" --check; then
  echo "== cargo test (inside the loopback network namespace)"
  "$netns" cargo test --all-targets --no-fail-fast
else
  echo "== cargo test (no network namespace can be made here: the DDS tests run with" \
       "localhost-only discovery, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, on their own ROS_DOMAIN_IDs)"
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST cargo test --all-targets --no-fail-fast
fi
if "$netns" --check; then
  echo "== the DDS tests' localhost-only fallback (where no namespace can be made), checked in a" \
       "namespace with a stand-in LAN interface: the tests pass and no IP packet goes out on it"
  scripts/localhost-fallback-check node_live rclpy_peers
fi
echo "== doc tests"
cargo test --doc

echo "== colcon workspace: the message package and the node, as a ROS 2 user builds them"
scripts/colcon-build.sh
