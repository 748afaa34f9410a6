#!/usr/bin/env python3
"""Could a learned detector tell a push from free motion better than the contact score does?

    .venv/bin/python models/tools/contact_detector_probe.py --rate 30hz --steps 6000

The node's `contact_score` compares the estimated tip with where the free-motion model g puts
it from the pressure commands alone. Its ceiling is g's error: with the *true* tip in place of
the estimate it separates pushes at a median ROC AUC of about 0.90 (`contact_ceiling.py`). A
push also bends the arm into a shape the pressures do not make, which the five IMUs see along
the whole arm, not only at the tip. This fits one MLP per input set to the push label (the
simulator's `/sim/push_wrench`, read from each training bag) of the push runs
`P*_<rate>`/`Q*_<rate>` of `out/arrays/train`:

- `imu+commands`: the five IMUs' readings of the last 0.4 s (one per layer, the placement drawn
  per sample from the trainable ones, its labels one-hot within each layer) and the commands
  in effect 0, 0.1, ..., 2 s before (what g reads);
- `imu`: the IMUs alone;
- `commands`: the commands alone (a sanity check: a push is random, so about 0.5).

Whole runs are held out (10%); each held-out run is read at one of the held-out placements
A-G, so neither its run nor its placement was trained on. The per-run ROC AUC (pushes against
free motion, the 0.5 s after a push left out, as `evaluate` counts them) is printed raw and
after the contact score's exponential window. No test or calibration bag is read. One thread.
"""
import argparse
import glob
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from models.training.evaluate import bag_truth, push_labels, roc_auc, smoothed  # noqa: E402
from models.training.protocol import (HELD_OUT_PLACEMENTS, LAYERS, MOUNTS_PER_LAYER,  # noqa: E402
                                      trainable_placements)

WINDOW_S = 0.4
COMMAND_LAGS_S = tuple(0.1 * k for k in range(21))
SETS = ('imu+commands', 'imu', 'commands')


class Run:
    """One run's per-tick arrays and push labels."""

    def __init__(self, path: Path, rate_hz: float):
        self.obs = np.load(path / 'obs.npy').reshape(-1, 20, 6)
        self.obs = np.concatenate([self.obs[..., :3] / 9.81, self.obs[..., 3:]], -1)
        self.action = np.load(path / 'action.npy') / 600.0  # kPa -> 0..1
        stamps = np.load(path / 'stamp_ns.npy')
        _, pushes = bag_truth(ROOT / 'out' / 'data' / 'train' / f'{path.name}.mcap')
        self.active, self.free = push_labels(stamps, pushes)
        self.window = max(1, round(WINDOW_S * rate_hz))
        self.lags = [round(s * rate_hz) for s in COMMAND_LAGS_S]
        self.first = max(self.window, max(self.lags) + 1)

    def ticks(self):
        return np.arange(self.first, len(self.active))

    def features(self, t, placement_idx):
        """[len(t), F] rows of every input set at ticks t, placements [len(t), 5] (0-based)."""
        win = np.stack([self.obs[t - k] for k in range(self.window)], 1)  # [n, W, 20, 6]
        imu = np.take_along_axis(win, placement_idx[:, None, :, None], 2)  # [n, W, 5, 6]
        onehot = np.zeros((len(t), LAYERS, MOUNTS_PER_LAYER), np.float32)
        for layer in range(LAYERS):
            onehot[np.arange(len(t)), layer, placement_idx[:, layer] % MOUNTS_PER_LAYER] = 1.0
        imu = np.concatenate([imu.reshape(len(t), -1), onehot.reshape(len(t), -1)], 1)
        commands = np.concatenate([self.action[t - k] for k in self.lags], 1)
        return {'imu+commands': np.concatenate([imu, commands], 1), 'imu': imu,
                'commands': commands}


def mlp(width_in):
    return torch.nn.Sequential(torch.nn.Linear(width_in, 512), torch.nn.ReLU(),
                               torch.nn.Linear(512, 256), torch.nn.ReLU(), torch.nn.Linear(256, 1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rate', default='30hz')
    ap.add_argument('--steps', type=int, default=6000)
    ap.add_argument('--batch', type=int, default=512)
    ap.add_argument('--runs', type=int, default=0, help='at most this many runs (0: all)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--smooth-s', type=float, default=0.3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    rate_hz = float(args.rate.removesuffix('hz'))
    paths = sorted(Path(p) for k in ('P', 'Q')
                   for p in glob.glob(str(ROOT / 'out' / 'arrays' / 'train' / f'{k}*_{args.rate}')))
    if args.runs:
        paths = paths[: args.runs]
    rng.shuffle(paths)
    n_val = max(1, len(paths) // 10)
    t0 = time.time()
    runs = [Run(p, rate_hz) for p in paths]
    val, train = runs[:n_val], runs[n_val:]
    print(f'{len(train)} training runs, {len(val)} held out, at {args.rate} '
          f'(loaded in {time.time() - t0:.0f} s)', flush=True)
    placements = np.array(trainable_placements()) - 1
    held_out = np.array(list(HELD_OUT_PLACEMENTS.values())) - 1
    # Training rows: pushes and free motion, the ticks just after a push left out.
    pool = [(i, t) for i, r in enumerate(train) for t in r.ticks() if r.active[t] or r.free[t]]
    pool = np.array(pool)
    print(f'{len(pool)} training ticks, {np.mean([train[i].active[t] for i, t in pool]):.3f} '
          'of them in a push', flush=True)

    def batch(size):
        pick = pool[rng.integers(len(pool), size=size)]
        z = placements[rng.integers(len(placements), size=size)]
        rows = {s: [] for s in SETS}
        labels = []
        for i in np.unique(pick[:, 0]):
            sel = pick[:, 0] == i
            f = train[i].features(pick[sel, 1], z[sel])
            for s in SETS:
                rows[s].append(f[s])
            labels.append(train[i].active[pick[sel, 1]])
        return ({s: torch.tensor(np.concatenate(rows[s]), dtype=torch.float32) for s in SETS},
                torch.tensor(np.concatenate(labels), dtype=torch.float32))

    probe, _ = batch(4)
    nets = {s: mlp(probe[s].shape[1]) for s in SETS}
    opts = {s: torch.optim.Adam(nets[s].parameters(), lr=1e-3) for s in SETS}
    scheds = {s: torch.optim.lr_scheduler.CosineAnnealingLR(opts[s], args.steps) for s in SETS}
    loss_fn = torch.nn.BCEWithLogitsLoss()
    t0 = time.time()
    for step in range(1, args.steps + 1):
        x, y = batch(args.batch)
        for s in SETS:
            opts[s].zero_grad()
            loss = loss_fn(nets[s](x[s]).squeeze(1), y)
            loss.backward()
            opts[s].step()
            scheds[s].step()
        if step % 500 == 0 or step == args.steps:
            print(f'step {step}/{args.steps} ({time.time() - t0:.0f} s)', flush=True)

    print(f'\nheld-out runs at held-out placements, ROC AUC per run (raw / {args.smooth_s} s window):')
    results = {s: ([], []) for s in SETS}
    for k, r in enumerate(val):
        t = r.ticks()
        z = np.repeat(held_out[k % len(held_out)][None], len(t), 0)
        f = r.features(t, z)
        for s in SETS:
            with torch.no_grad():
                logit = nets[s](torch.tensor(f[s], dtype=torch.float32)).squeeze(1).numpy()
            smooth = smoothed(logit, rate_hz, args.smooth_s)
            for out, score in zip(results[s], (logit, smooth)):
                auc = roc_auc(score[r.active[t]], score[r.free[t]])
                if auc is not None:
                    out.append(auc)
    for s in SETS:
        raw, smooth = (np.array(v) for v in results[s])
        print(f'  {s:13s} raw median {np.median(raw):.3f} min {raw.min():.3f} | smoothed median '
              f'{np.median(smooth):.3f} min {smooth.min():.3f} (10th pct {np.percentile(smooth, 10):.3f}, '
              f'{(smooth >= 0.95).mean():.0%} of runs >= 0.95)')


if __name__ == '__main__':
    main()
