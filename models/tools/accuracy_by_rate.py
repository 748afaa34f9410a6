#!/usr/bin/env python3
"""Position accuracy per rate on training-side bags, measured by the node: models compared
before any of them meets the test bags.

The calibration set's `C*` bags run at a few random training rates and its pooled MAE is ruled
by the low rates' large errors, so it cannot tell a model better at 25-50 Hz and worse at 5 Hz
from one better everywhere. This replays the per-rate calibration bags (`R*`, 6 at each of the
11 training rates, trainable placements, run seeds 3200..; never trained or tested on) with each
model through `denkf replay --from-bag` (E = 32, seed 0) and prints, per rate and for the rate
groups of the targets (25-50 Hz and 5-12 Hz among the training rates), the pooled position MAE
(mm, % of the tip's RMS spread), with the filter and the sensor model alone:

    .venv/bin/python models/tools/accuracy_by_rate.py models/denkf-pe-te-timed-more-steps \
        out/candidates/denkf-pe-te-timed-rate-weighted --json out/accuracy_by_rate.json
"""
import argparse
import json
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from models.training.__main__ import denkf_binary  # noqa: E402
from models.training.calibrate import bag_rate, rate_bags  # noqa: E402
from models.training.evaluate import bag_truth, pooled, replay  # noqa: E402

ESTIMATORS = ('denkf', 'sensor_only')
GROUPS = {'25-50 Hz': (25.0, 50.0), '5-12 Hz': (5.0, 12.0)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('models', type=Path, nargs='+', help='model directories')
    ap.add_argument('--calibration', type=Path, default=ROOT / 'out' / 'data' / 'calibration')
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--json', type=Path, help='also write the figures here')
    args = ap.parse_args()
    bags = rate_bags(args.calibration)
    if not bags:
        raise SystemExit(f'no R* bags in {args.calibration}: python -m models.training prepare '
                         '--sets calibration')
    spread = {b: bag_truth(b)[0] for b in bags}
    exe = denkf_binary()
    report = {}
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.jobs) as pool:
        for model in args.models:
            for estimator in ESTIMATORS:
                rows = list(pool.map(lambda b: dict(
                    replay(exe, b, model, estimator, Path(tmp))[0], bag=b), bags))
                for r in rows:
                    r['pos_pct_spread'] = 100.0 * r['pos_mae_mm'] / spread[r['bag']]
                    r['rate_hz'] = bag_rate(r['bag'])
                figures = {f'{hz:g} Hz': pooled([r for r in rows if r['rate_hz'] == hz])
                           for hz in sorted({r['rate_hz'] for r in rows})}
                figures.update({name: pooled([r for r in rows if lo <= r['rate_hz'] <= hi])
                                for name, (lo, hi) in GROUPS.items()})
                report[f'{model.name} {estimator}'] = figures
                print(f'{model.name} {estimator}: ' + ', '.join(
                    f'{k} {v["pos_mae_mm"]:.2f} mm ({v["pos_pct_spread"]:.2f}%)'
                    for k, v in figures.items()), flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + '\n')


if __name__ == '__main__':
    main()
