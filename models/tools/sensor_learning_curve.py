#!/usr/bin/env python3
"""Learning curve of the sensor module alone: how far training length takes it.

    .venv/bin/python models/tools/sensor_learning_curve.py --steps 30000 --rate 30hz \
        --out out/sensor-curve            # writes curve.log, curve.json, curve.png there
    .venv/bin/python models/tools/sensor_learning_curve.py --plot out/sensor-curve/curve.log
    .venv/bin/python models/tools/sensor_learning_curve.py --plot A/curve.log B/curve.log --png C.png
    .venv/bin/python models/tools/sensor_learning_curve.py --rate '*hz' --augment --steps 15000 \
        --spacing 0.0333333333 --out out/probe-timed/allhz-s30   # the window fixed in time

The sanity check beside the staged trainer (models/training/train.py): the pipeline's own
`nets.Sensor` (the shipped architecture: the last 12 observations of each IMU with its label's
positional embedding through one shared encoder, the newest pressure command) fitted to the tip
position only, on the push runs `P*_<rate>` (`--runs 'P*,Q*'`: both push sets) of
`out/arrays/train` (python -m models.training prepare), with a placement drawn per sample (never
a held-out one). Validation is the last 10% of every run, as in the trainer; no calibration
bag is read, and a test bag only with `--test` after training (the held-out placements A-G at
every test rate, read through the node's input stage, `denkf extract --from-bag`: the Euclidean
and per-axis MAE per condition and per rate, into curve.json; the network is saved as
sensor.pt). Every 1000 steps it logs
the position MAE (mm) on 8192 validation ticks and on 8192 training ticks (no augmentation),
one thread, AdamW with the trainer's cosine decay.

    .venv/bin/python models/tools/sensor_learning_curve.py --runs 'P*,Q*' --rate 30hz \
        --max-runs 1090 --steps 24000 --spacing 0.0333333333 --label-code one_hot \
        --action-lags 0,0.1,0.2,0.3 --test out/data/test --test-rate 30 --out out/probe-30hz
"""
import argparse
import glob
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

LINE = re.compile(r'step (\d+) loss \S+ val MAE ([\d.]+) train ([\d.]+) mm (\d+)s')


def plot(logs, png: Path):
    """Validation (solid) and training (dashed) MAE against steps, one colour per curve.log."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, log in enumerate(logs):
        rows = [tuple(float(v) for v in m.groups()) for m in map(LINE.search, log.read_text()
                                                                  .splitlines()) if m]
        steps, val, train, _ = zip(*rows)
        label = log.parent.name if len(logs) > 1 else ''
        colour = f'C{i}'
        ax.plot(steps, val, 'o-', color=colour,
                label=f'{label} validation (last 10% of each run)'.strip())
        ax.plot(steps, train, 's--', color=colour, label=f'{label} training ticks'.strip())
    ax.set_xlabel('steps (batch 512)')
    ax.set_ylabel('tip position MAE (mm)')
    ax.set_yscale('log')
    ax.grid(True, which='both', alpha=0.3)
    ax.set_title('sensor module alone: ' + ', '.join(log.parent.name for log in logs))
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    print(f'wrote {png}')


def train(args):
    import torch
    from models.training import nets
    from models.training.data import Normalisation, Samples, load_runs, split_run
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    dirs = sorted(d for prefix in args.runs.split(',')
                  for d in glob.glob(str(args.data / f'{prefix}_{args.rate}')))
    if not dirs:
        raise SystemExit(f'no runs {args.runs} at {args.data}/*_{args.rate} '
                         '(python -m models.training prepare)')
    dirs = dirs[:args.max_runs] if args.max_runs else dirs
    split = [split_run(r, 0.1) for r in load_runs(dirs, True)]
    train_runs, val_runs = [t for t, _ in split], [v for _, v in split]
    norm = Normalisation.fit(train_runs)
    w = args.window
    lags = [float(v) for v in args.action_lags.split(',')] if args.action_lags else None
    s_train, s_val = (Samples(runs, norm, 8, None, w, args.spacing)
                      for runs in (train_runs, val_runs))

    def batch(s, rng, size, augment):
        x, y, present, labels, rate, action = s.ticks_batch(
            rng, size, 0.15 * augment, 0.03 * augment, 0.05 * augment, lags)
        return x[:, :3], y, present, labels, rate, action

    model = nets.Sensor(obs_dim=3, window=w, mask_p=0.0, label_code=args.label_code,
                        action_dim=40 * (len(lags) if lags else 1),
                        encoder=tuple(args.encoder), hidden=tuple(args.hidden))
    rng, fixed = np.random.default_rng(args.seed), np.random.default_rng(args.seed + 8)
    val, trv = batch(s_val, fixed, 8192, 0), batch(s_train, fixed, 8192, 0)
    opt = torch.optim.AdamW(model.parameters(), args.lr, weight_decay=1e-4)
    std = torch.tensor(norm.state_std[:3], dtype=torch.float32)

    def mae(b):
        with torch.no_grad():
            out, _ = model(b[1], b[3], b[2], b[4], b[5], None, None)
        return float(((out - b[0]) * std).norm(dim=1).mean() * 1000.0)

    args.out.mkdir(parents=True, exist_ok=True)
    log = (args.out / 'curve.log').open('w')
    print(f'{len(dirs)} runs, {len(s_train.all_ticks)} training ticks, '
          f'{sum(p.numel() for p in model.parameters())} parameters', file=log, flush=True)
    t0, curve = time.time(), []
    for step in range(args.steps + 1):
        lr = args.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * step / args.steps)))
        for g in opt.param_groups:
            g['lr'] = lr
        x, y, present, labels, rate, action = batch(s_train, rng, 512, int(args.augment))
        out, _ = model(y, labels, present, rate, action, None, None)
        loss = ((out - x) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 1000 == 0:
            row = (step, mae(val), mae(trv), time.time() - t0)
            curve.append(row)
            line = (f'step {row[0]} loss {float(loss.detach()):.4f} val MAE {row[1]:.2f} '
                    f'train {row[2]:.2f} mm {row[3]:.0f}s')
            print(line, file=log, flush=True)
            print(line, flush=True)
    log.close()
    torch.save({'sensor': model.state_dict(), 'normalisation': norm.to_json(),
                'args': {k: str(v) for k, v in vars(args).items()}}, args.out / 'sensor.pt')
    test = test_figures(model, norm, std, args, lags) if args.test else None
    (args.out / 'curve.json').write_text(json.dumps(
        {'rate': args.rate, 'runs_glob': args.runs, 'steps': args.steps, 'augment': args.augment,
         'runs': len(dirs), 'label_code': args.label_code, 'action_lags_s': lags,
         'encoder': list(args.encoder), 'hidden': list(args.hidden),
         'obs_window_spacing_s': args.spacing, 'test_bags': test,
         'curve': [dict(zip(('step', 'val_mae_mm', 'train_mae_mm', 'seconds'), r))
                   for r in curve]}, indent=1) + '\n')
    plot([args.out / 'curve.log'], args.out / 'curve.png')


def test_figures(model, norm, std, args, lags):
    """The fitted sensor on the held-out test bags (`args.test`, placements A-G at 5-50 Hz):
    each bag read by the node's input stage (`denkf extract --from-bag`), the tip estimated at
    every tick with a new set from the window there (at rates other than the training one,
    entries interpolated to the window fixed in time with `--spacing`), against the bag's true
    tip at the tick's stamp. Prints and returns the Euclidean and per-axis MAE per condition."""
    import tempfile

    import torch
    from tqdm import tqdm

    from models.tools.per_axis_error import bag_row, errors_at, report
    from models.training.__main__ import denkf_binary
    from models.training.data import Samples, load_run
    from models.training.evaluate import test_bags
    from models.training.prepare import run_denkf
    exe, rows = denkf_binary(), []
    mean = torch.tensor(norm.state_mean[:3], dtype=torch.float32)
    with tempfile.TemporaryDirectory() as tmp, torch.no_grad():
        for bag, _, rate in tqdm(test_bags(args.test), desc='test bags', unit='bag'):
            run_denkf([str(exe), 'extract', str(bag), '--from-bag', '--out', tmp])
            run = load_run(Path(tmp) / bag.stem, True)
            samples = Samples([run], norm, 1, None, args.window, args.spacing)
            ticks = np.nonzero(run.has_obs)[0]
            estimate = []
            for chunk in np.array_split(ticks, max(1, len(ticks) // 2048)):
                _, y, present, labels, r, action = samples.ticks_batch(
                    None, 0, 0.0, 0.0, 0.0, lags, pick=chunk)
                r = r if args.test_rate is None else torch.full_like(r, args.test_rate)
                out, _ = model(y, labels, present, r, action, None, None)
                estimate.append(((out * std + mean) * 1000.0).numpy())
            stamps = np.load(Path(tmp) / bag.stem / 'stamp_ns.npy')[ticks].astype(float)
            rows.append(bag_row(bag, rate, errors_at(stamps, np.concatenate(estimate), bag)))
    name = f'sensor alone ({args.out.name})'
    figures = report(name, rows)
    by_rate = report(name, rows, [(f'{rate} Hz', lambda r, rate=rate: r['rate_hz'] == rate)
                                  for rate in sorted({r['rate_hz'] for r in rows})])
    return {'conditions': figures, 'by_rate': by_rate, 'test_rate_hz': args.test_rate}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--data', type=Path, default=ROOT / 'out' / 'arrays' / 'train')
    ap.add_argument('--rate', default='30hz', help="the runs' rate, after '_' (a glob: *hz for all)")
    ap.add_argument('--runs', default='P*',
                    help="which runs, comma-separated globs before '_<rate>' (P*,Q*: both push sets)")
    ap.add_argument('--steps', type=int, default=30000)
    ap.add_argument('--lr', type=float, default=1e-3)
    ap.add_argument('--window', type=int, default=12)
    ap.add_argument('--spacing', type=float, default=None,
                    help='a window fixed in time: entries this many seconds apart, interpolated '
                         '(default: the last --window observations)')
    ap.add_argument('--augment', action='store_true',
                    help="the trainer's IMU drop-outs and cut windows")
    ap.add_argument('--label-code', default='sinusoidal', choices=('sinusoidal', 'one_hot'),
                    help="how the encoder sees a mount's label")
    ap.add_argument('--action-lags', default='',
                    help='pressure commands at these lags (s, comma-separated) instead of the newest')
    ap.add_argument('--encoder', type=int, nargs=2, default=(128, 256),
                    help="the per-IMU encoder's widths (the shipped sensor's: 128 256)")
    ap.add_argument('--hidden', type=int, nargs=2, default=(512, 256),
                    help="the head's widths after the concatenated encodings (shipped: 512 256)")
    ap.add_argument('--max-runs', type=int, default=0,
                    help='only the first this many runs (in name order; 0: all)')
    ap.add_argument('--test', type=Path, default=None,
                    help='after training, estimate the held-out test bags in this directory '
                         '(out/data/test) and print the Euclidean and per-axis MAE per condition')
    ap.add_argument('--test-rate', type=float, default=None,
                    help="with --test, give the sensor this rate at every test bag (a sensor "
                         "trained at one rate: its rate features as in training, the window "
                         "interpolated to that rate's spacing with --spacing)")
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--out', type=Path, default=ROOT / 'out' / 'sensor-curve')
    ap.add_argument('--plot', type=Path, nargs='+',
                    help='only plot existing curve.log files (several: one figure, to compare)')
    ap.add_argument('--png', type=Path, help='where --plot writes (default: beside the first log)')
    args = ap.parse_args()
    if args.plot:
        plot(args.plot, args.png or args.plot[0].with_suffix('.png'))
    else:
        train(args)


if __name__ == '__main__':
    main()
