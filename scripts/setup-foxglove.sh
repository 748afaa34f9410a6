#!/usr/bin/env bash
# Foxglove's TypeScript MCAP/ROS 2 stack for the bag interop test
# (tests/bag_interop.rs: foxglove_typescript_decodes_every_message_of_the_shipped_bags_and_a_replay,
# running tests/interop/foxglove/decode_bags.mjs): `npm ci` of tests/interop/foxglove/package-lock.json
# (@mcap/core, @foxglove/rosmsg, @foxglove/rosmsg2-serialization, @foxglove/wasm-zstd and
# @foxglove/wasm-lz4; ~5 MB) into tests/interop/foxglove/node_modules. Needs Node.js 20 or newer
# and npm. Safe to run again: skipped while node_modules matches the lock file (its sha256 in
# node_modules/.package-lock.sha).
#
# To change a version: edit package.json there, then
# `npm install --no-audit --no-fund --omit-lockfile-registry-resolved` in that directory (the lock
# file names no registry, so `npm ci` uses whichever one npm is configured with).
set -euo pipefail
cd "$(dirname "$0")/.."
dir=tests/interop/foxglove

if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
  echo "setup-foxglove: needs node (20 or newer) and npm, not found on PATH:" \
       "install them (Debian/Ubuntu: apt-get install nodejs npm) and run scripts/setup-foxglove.sh again" >&2
  exit 1
fi
major=$(node -p 'process.versions.node.split(".")[0]')
if [ "$major" -lt 20 ]; then
  echo "setup-foxglove: @foxglove/rosmsg2-serialization needs Node.js 20 or newer; node is $(node --version)" >&2
  exit 1
fi

stamp=$dir/node_modules/.package-lock.sha
want=$(sha256sum "$dir/package-lock.json" | cut -d' ' -f1)
if [ ! -d "$dir/node_modules" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup-foxglove: npm ci in $dir (Foxglove's MCAP and ROS 2 message packages: ~5 MB)"
  (cd "$dir" && npm ci --no-audit --no-fund)
  echo "$want" > "$stamp"
fi
echo "setup-foxglove: done (node $(node --version): $dir/node_modules)"
