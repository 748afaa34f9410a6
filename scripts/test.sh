#!/usr/bin/env bash
# The whole test suite, as CI runs it: set-up, formatting, lints, then every test.
# Tests that start DDS participants run inside ../shared/tools/loopback-netns (loopback only).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

scripts/setup.sh --train

echo "== cargo fmt --check"
cargo fmt --all -- --check

echo "== cargo clippy --all-targets -- -D warnings"
cargo clippy --quiet --all-targets -- -D warnings

netns="$root/../shared/tools/loopback-netns"
if [ ! -x "$netns" ]; then
  echo "test: $netns not found: the DDS tests need it" >&2
  exit 1
fi

echo "== cargo test (inside the loopback network namespace)"
"$netns" cargo test --all-targets --no-fail-fast
echo "== doc tests"
cargo test --doc
