#!/usr/bin/env python3
"""How far a filter can get below its sensor: the sensor's error over time.

    .venv/bin/python models/tools/sensor_error_correlation.py \
        --checkpoint out/train/denkf-pe-te/checkpoint.pt --rate 30hz

On held-out time (the last 10% of the push runs `P*_<rate>` of `out/arrays/train`, as the
trainer splits them; no test or calibration bag is read), the deterministic sensor of a
checkpoint runs over contiguous windows; printed: its position MAE, the autocorrelation of its
position error at lags of 1 to 60 ticks, and the MAE left after a centred moving average of k
ticks (what averaging with a perfect transition model could reach). An error correlated over
many ticks is not removed by a filter whose transition drifts within that time.
"""
import argparse
import glob
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from models.training.data import (Normalisation, Samples, load_runs, split_run,  # noqa: E402
                                  window_time)
from models.training.nets import DenkfNets, draw_masks  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--checkpoint', type=Path, required=True)
    ap.add_argument('--rate', default='30hz', help='the runs P*_<rate> (e.g. 10hz, 50hz)')
    ap.add_argument('--runs', type=int, default=24, help='how many runs of that rate')
    ap.add_argument('--window', type=int, default=90, help='ticks per contiguous window')
    ap.add_argument('--data', type=Path, default=ROOT / 'out' / 'arrays' / 'train')
    args = ap.parse_args()
    torch.set_num_threads(1)

    ck = torch.load(args.checkpoint, weights_only=False)
    c = ck['config']
    nets = DenkfNets.from_config(c)
    nets.load_state_dict(ck['nets'])
    nets.eval()
    norm = Normalisation.from_json(ck['norm'])
    dirs = sorted(glob.glob(str(args.data / f'P*_{args.rate}')))[:args.runs]
    if not dirs:
        raise SystemExit(f'no runs P*_{args.rate} under {args.data} (python -m models.training '
                         'prepare makes them)')
    held_out = [v for _, v in (split_run(r, c.get('validation_share', 0.1))
                               for r in load_runs([Path(d) for d in dirs], True))]
    samples = Samples(held_out, norm, args.window, None, c.get('obs_window', 1), *window_time(c))
    state, obs, present, action, labels, rate = samples.windows(
        np.random.default_rng(0), 0, fixed=samples.fixed_windows(96, args.window))
    b, length, _ = obs.shape
    sensor = nets.sensor
    ones = draw_masks(sensor.mask_sizes, b * length, 0.0, ones=True)
    with torch.no_grad():
        s, _ = sensor(obs.reshape(b * length, -1), labels.repeat_interleave(length, 0),
                      present.reshape(b * length, -1), rate.repeat_interleave(length, 0),
                      action.reshape(b * length, -1), *ones)
    s = s.reshape(b, length, -1)
    std = torch.tensor(norm.state_std[:3])
    # e [B, L, 3]: the sensor's position error, mm
    e = ((s[..., :3] - state[:, 1:, :3]) * std).numpy() * 1000.0
    hz = float(args.rate.rstrip('hz'))
    print(f'{args.rate}: {b} held-out windows of {length} ticks, sensor position MAE '
          f'{np.linalg.norm(e, axis=2).mean():.2f} mm')
    var = float((e ** 2).mean())
    for lag in (1, 2, 3, 5, 10, 20, 30, 60):
        if lag < length:
            r = float((e[:, lag:] * e[:, :-lag]).mean()) / var
            print(f'  lag {lag:3d} ticks ({lag / hz:.2f} s): error autocorrelation {r:.3f}')
    for k in (3, 9, 30):
        if k < length:
            kernel = np.ones(k) / k
            averaged = np.apply_along_axis(lambda v: np.convolve(v, kernel, mode='valid'), 1, e)
            print(f'  after a centred {k}-tick moving average: '
                  f'{np.linalg.norm(averaged, axis=2).mean():.2f} mm')


if __name__ == '__main__':
    main()
