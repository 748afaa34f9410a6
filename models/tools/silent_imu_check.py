#!/usr/bin/env python3
"""Accuracy with one IMU silent, measured by the node: does a model still hold up when a mount
stops sending (a loose cable, a driver restart)?

    .venv/bin/python models/tools/silent_imu_check.py models/denkf-pe-te-timed-more-runs-14 \
        out/candidates/denkf-pe-te-timed-less-dropout-15

Six training-side bags (trainable placements, run seeds 3400-3405, never trained or tested on;
120 s with random pushes at 10 and 30 Hz) are simulated once into `--bags`, each with one IMU
silent from 20 to 100 s (`denkf sim --silent`); each model replays them (`denkf replay
--from-bag`, E = 32, seed 0, the shipped params) and the pooled position MAE is printed for the
whole bags and for the silent stretch alone, beside the sensor model alone.
"""
import argparse
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from models.training.__main__ import denkf_binary  # noqa: E402
from models.training.evaluate import bag_truth, pooled, replay  # noqa: E402
from models.tools.per_axis_error import errors_at, stamped  # noqa: E402
from models.tools.rate_floor import poses  # noqa: E402

# (placement, silent mount, rate Hz, run seed): one IMU of a middle layer silent in each.
BAGS = (
    ((2, 6, 11, 15, 19), 11, 10, 3400), ((2, 6, 11, 15, 19), 11, 30, 3401),
    ((3, 8, 10, 14, 17), 8, 10, 3402), ((3, 8, 10, 14, 17), 8, 30, 3403),
    ((4, 5, 12, 13, 20), 13, 10, 3404), ((4, 5, 12, 13, 20), 13, 30, 3405),
)
SILENT_S = (20.0, 100.0)
DURATION_S = 120


def simulate(exe: Path, out: Path):
    """The bags, simulated where missing; [(bag, rate)]."""
    out.mkdir(parents=True, exist_ok=True)
    bags = []
    for placement, silent, rate, seed in BAGS:
        bag = out / f'S{seed}_{rate}hz_silent{silent:02d}.mcap'
        if not bag.is_file():
            subprocess.run([str(exe), 'sim', '--out', str(bag), '--rate', str(rate), '--seed',
                            str(seed), '--duration', str(DURATION_S), '--imu-locations',
                            ','.join(map(str, placement)), '--pushes', '--silent',
                            f'{silent}:{SILENT_S[0]}:{SILENT_S[1]}'],
                           check=True, capture_output=True)
        bags.append((bag, rate))
    return bags


def silent_stretch_mae(estimates: Path, bag: Path):
    """(MAE mm, count) of the estimates stamped inside the silent stretch."""
    t_est, p_est = stamped(poses(estimates, '/denkf/pose'))
    t = (t_est - min(poses(bag, '/sim/tip_pose_true'))) * 1e-9
    inside = (t >= SILENT_S[0]) & (t <= SILENT_S[1])
    e = errors_at(t_est[inside], p_est[inside], bag)
    return float(np.linalg.norm(e, axis=1).mean()), len(e)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('models', type=Path, nargs='+', help='model directories')
    ap.add_argument('--bags', type=Path, default=ROOT / 'out' / 'data' / 'silent_imu')
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--json', type=Path, help='also write the figures here')
    args = ap.parse_args()
    exe = denkf_binary()
    bags = simulate(exe, args.bags)
    report = {}
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.jobs) as pool:
        for model in args.models:
            def one(case):
                bag, rate = case
                summary, est = replay(exe, bag, model, 'denkf', Path(tmp))
                stretch, n = silent_stretch_mae(est, bag)
                est.unlink()
                sensor, _ = replay(exe, bag, model, 'sensor_only', Path(tmp))
                return {**summary, 'bag': bag.name, 'rate_hz': rate, 'silent_mae_mm': stretch,
                        'pos_pct_spread': 100.0 * summary['pos_mae_mm'] / bag_truth(bag)[0],
                        'silent_matched': n, 'sensor_pos_mae_mm': sensor['pos_mae_mm']}
            rows = list(pool.map(one, bags))
            whole = pooled(rows)
            n = sum(r['silent_matched'] for r in rows)
            stretch = sum(r['silent_mae_mm'] * r['silent_matched'] for r in rows) / n
            sensor = sum(r['sensor_pos_mae_mm'] * r['matched'] for r in rows) / whole['matched']
            report[model.name] = {'pos_mae_mm': whole['pos_mae_mm'], 'silent_mae_mm': stretch,
                                  'sensor_pos_mae_mm': sensor,
                                  'bags': {r['bag']: r['pos_mae_mm'] for r in rows}}
            print(f'{model.name}: {whole["pos_mae_mm"]:.2f} mm over the {len(rows)} bags, '
                  f'{stretch:.2f} mm while an IMU is silent (sensor alone {sensor:.2f}); per bag '
                  + ', '.join(f'{r["bag"]} {r["pos_mae_mm"]:.2f}' for r in rows), flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + '\n')


if __name__ == '__main__':
    main()
