#!/usr/bin/env bash
# Regenerates the shipped bags in bags/ from their seeds (byte-identical: the simulator is
# deterministic). Run seeds 9001-9099 are reserved for shipped and held-out bags: training data
# (`denkf datasets`, seeds from 1000) never uses them.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
denkf=target/release/denkf
mkdir -p bags
# The demo: the paper's example placement, 30 Hz, a minute with human pushes.
$denkf sim --out bags/demo_30hz.mcap --duration 60 --rate 30 --imu-locations 1,5,9,14,18 --seed 9001 --pushes
# Faults: a silent IMU, NaN values, late messages, a clock offset and extra jitter, at 50 Hz.
$denkf sim --out bags/faults_50hz.mcap --duration 20 --rate 50 --imu-locations 1,5,9,14,18 --seed 9002 \
  --silent 9:5:8 --nan 14:10:11 --late 18:14:15:0.2 --clock-offset 5=3 --jitter-ms 1
# Another placement and rate: the paper's D3 at 10 Hz.
$denkf sim --out bags/d3_10hz.mcap --duration 60 --rate 10 --placement 3 --seed 9003 --pushes
ls -l bags
