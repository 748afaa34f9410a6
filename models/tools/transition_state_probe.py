#!/usr/bin/env python3
"""Is the tip's pose and velocity a state? How well the tip can be predicted ahead from it, and
from what else a transition could be given.

    .venv/bin/python models/tools/transition_state_probe.py --rate 30hz --horizons 1 9

The filter gains on its sensor only where its transition carries the estimate across the time
the sensor's error is correlated (`sensor_error_correlation.py`: about 0.3 s). The shipped
transition sees the tip's pose, its velocity and the newest pressure command. The simulated
arm's own state is larger: 15 configuration coordinates and their rates, and 40 valve pressures
that follow the commands with a lag of about 80 ms. This fits one small MLP per input set to
the change of the true tip position over h ticks, on the push runs `P*_<rate>`/`Q*_<rate>` of
`out/arrays/train` (or others, `--runs M*`; whole runs held out for validation: no test or
calibration bag is read), and prints the validation MAE of each:

- `markov`: the tip's pose and velocity at t and the commands at t and t + h (what the shipped
  transition sees over the step);
- `+commands`: and the commands of the last 0.4 s (what the valves still follow);
- `+tip history`: and the tip positions of the last 0.4 s (what the configuration's dynamics
  leave in the tip's path);
- `+both`.

Beside them, the constant-velocity guess. One thread; a few minutes per horizon.
"""
import argparse
import glob
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
HISTORY_S = (0.1, 0.2, 0.3, 0.4)


def load(paths, horizon, lags, rng, per_run):
    """Per input set, the feature rows and the targets (the position change over `horizon`
    ticks, mm) of `per_run` random ticks of each run."""
    rows = {name: [] for name in ('markov', '+commands', '+tip history', '+both')}
    targets, cv = [], []
    first = max(lags) + 1
    for path in paths:
        state = np.load(Path(path) / 'state.npy')
        action = np.load(Path(path) / 'action.npy').astype(np.float64) / 600.0  # kPa -> 0..1
        n = len(state)
        if n <= first + horizon:
            continue
        t = rng.integers(first, n - horizon, per_run)
        p = state[:, :3] * 1000.0  # mm
        v = p[t] - p[t - 1]  # mm per tick
        pose = np.concatenate([p[t], state[t, 3:], v], 1)
        commands = np.concatenate([action[t], action[t + horizon]], 1)
        past_commands = np.concatenate([action[t - k] for k in lags], 1)
        past_tip = np.concatenate([p[t - k] - p[t] for k in lags], 1)
        markov = np.concatenate([pose, commands], 1)
        rows['markov'].append(markov)
        rows['+commands'].append(np.concatenate([markov, past_commands], 1))
        rows['+tip history'].append(np.concatenate([markov, past_tip], 1))
        rows['+both'].append(np.concatenate([markov, past_commands, past_tip], 1))
        targets.append(p[t + horizon] - p[t])
        cv.append(v * horizon)
    return ({k: np.concatenate(v).astype(np.float32) for k, v in rows.items()},
            np.concatenate(targets).astype(np.float32), np.concatenate(cv))


def fit(x, y, xv, yv, steps, seed):
    """Validation position MAE (mm, the 3-d distance) of a 2 x 256 MLP fitted to y."""
    torch.manual_seed(seed)
    mean, std = x.mean(0), x.std(0) + 1e-6
    scale = float(np.abs(y).mean() + 1e-6)
    x, xv = torch.from_numpy((x - mean) / std), torch.from_numpy((xv - mean) / std)
    y = torch.from_numpy(y / scale)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.GELU(),
                              torch.nn.Linear(256, 256), torch.nn.GELU(), torch.nn.Linear(256, 3))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        i = torch.randint(0, len(x), (512,), generator=g)
        loss = (net(x[i]) - y[i]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        pred = net(xv).numpy() * scale
    return float(np.linalg.norm(pred - yv, axis=1).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rate', default='30hz')
    ap.add_argument('--runs', default='P*,Q*',
                    help="the runs' name patterns, comma-separated (M*: free motion, no pushes)")
    ap.add_argument('--horizons', type=int, nargs='+', default=[1, 9], help='ticks ahead')
    ap.add_argument('--steps', type=int, default=6000)
    ap.add_argument('--per-run', type=int, default=400, help='ticks drawn per run')
    ap.add_argument('--data', type=Path, default=ROOT / 'out' / 'arrays' / 'train')
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    paths = sorted(p for pattern in args.runs.split(',')
                   for p in glob.glob(str(args.data / f'{pattern}_{args.rate}')))
    if len(paths) < 10:
        sys.exit(f'{args.data}: {len(paths)} runs {args.runs} at {args.rate}; run `prepare` '
                 'first')
    rate = float(args.rate.removesuffix('hz'))
    lags = [max(1, round(s * rate)) for s in HISTORY_S]
    held = len(paths) // 10
    rng = np.random.default_rng(args.seed)
    print(f'{len(paths)} runs at {args.rate} ({held} held out), history lags {lags} ticks')
    for h in args.horizons:
        x, y, _ = load(paths[held:], h, lags, rng, args.per_run)
        xv, yv, cv = load(paths[:held], h, lags, rng, args.per_run)
        moved = float(np.linalg.norm(yv, axis=1).mean())
        guess = float(np.linalg.norm(cv - yv, axis=1).mean())
        print(f'h = {h} ticks ({h / rate:.2f} s): the tip moves {moved:.2f} mm; '
              f'constant velocity errs by {guess:.2f} mm')
        for name in x:
            mae = fit(x[name], y, xv[name], yv, args.steps, args.seed)
            print(f'  {name:13s} {x[name].shape[1]:4d} inputs: {mae:.2f} mm', flush=True)


if __name__ == '__main__':
    main()
