#!/usr/bin/env bash
# The main job on the embedded default: the shipped demo bag (the simulated arm, 60 s at 30 Hz,
# with human pushes) through the estimator's input pipeline: what is in it, how its six inputs
# synchronise under the shipped configuration, the whole estimator pipeline over it (sync ->
# DEnKF on ONNX Runtime -> estimates bag) with the default models (models/denkf-pe-te-bands, a
# model per rate band, trained on simulated data sets of this arm), the accuracy against the ground truth, and plots of the run.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh >/dev/null
cargo build --release --quiet
denkf=target/release/denkf
bag=bags/demo_30hz.mcap
out=${DEMO_OUT:-out/demo}
mkdir -p "$out"
echo "== $bag"
$denkf bag info "$bag"
echo
echo "== synchronisation with launch_configs/arm_default.yaml"
$denkf sync-report "$bag" --params-file launch_configs/arm_default.yaml --summary-only
echo
echo "== replay through the DEnKF (models/denkf-pe-te-bands), then the sensor model alone for comparison"
$denkf replay "$bag" --params-file launch_configs/arm_default.yaml --out "$out/estimates.mcap" --plots "$out"
$denkf replay "$bag" --params-file launch_configs/arm_default.yaml -- --ros-args -p filter.estimator:=sensor_only | grep accuracy
echo
echo "== plots"
.venv/bin/python scripts/plot_run.py "$bag" --out "$out"
