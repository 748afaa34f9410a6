#!/usr/bin/env python3
"""Checks that the trainer's samples, built one run at a time, are the runs' ticks end to end.

    .venv/bin/python models/tools/samples_check.py --data out/arrays/train --runs 'P*hz'

The trainer reads its runs from disk one at a time (`data.RunParts`), fits the normalisation
with running sums (`data.running_sum`) and writes each run's ticks into arrays allocated once
(`data.Samples`), so that the runs are never all in memory. This tool loads the same runs at
once and checks, against a reference written here the plain way (every run normalised, then
concatenated):
- the normalisation is exactly numpy's mean and std of the concatenated valid ticks;
- the training and validation samples (windows fixed in time, and the last W observations)
  hold exactly the reference arrays, and draw exactly the same batches for a seed, whether
  built from the runs on disk or from the runs in memory;
- with the readings stored in float16 they hold the reference's in float16, and draw the same
  batches to within that rounding.
Exits 1, naming the array, on any difference.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from models.training.data import (STD_FLOOR, Normalisation, RunParts, Samples,  # noqa: E402
                                  load_runs, split_run, window_histories)
from models.training.train import resolve_runs  # noqa: E402

SHARE = 0.1


def reference_normalisation(runs):
    """numpy's statistics of the valid ticks of all `runs` concatenated (float64)."""
    def stats(x):
        return x.mean(axis=0), np.maximum(x.std(axis=0), STD_FLOOR)
    s = np.concatenate([r.state[r.valid] for r in runs])
    o = np.concatenate([r.obs[r.valid].reshape(-1, 6) for r in runs]).astype(np.float64)
    a = np.concatenate([r.action[r.valid] for r in runs]).astype(np.float64)
    return stats(s), stats(o), stats(a)


def reference_arrays(runs, norm, window, spacing_s, max_gap_s, obs_dtype=np.float32):
    """The samples' arrays the plain way: each run normalised, then all concatenated (the
    readings rounded once, from float64 to `obs_dtype`)."""
    by_imu = spacing_s is not None and any(
        bool(np.any(r.present[r.has_obs] < 0.5)) for r in runs)
    out = {k: [] for k in ('state', 'obs', 'present', 'action', 'hist', 'hist_newer',
                           'hist_weight')}
    offset = 0
    for r in runs:
        out['state'].append(((np.nan_to_num(r.state) - norm.state_mean) / norm.state_std)
                            .astype(np.float32))
        out['obs'].append(((r.obs - norm.obs_mean[:6]) / norm.obs_std[:6]).astype(obs_dtype))
        out['present'].append(r.present.astype(np.uint8))
        out['action'].append(((r.action - norm.action_mean) / norm.action_std)
                             .astype(np.float32))
        h, h1, w1 = window_histories(r, window, spacing_s, max_gap_s, by_imu)
        out['hist'].append(np.where(h >= 0, h + offset, -1).astype(np.int32))
        out['hist_newer'].append(np.where(h1 >= 0, h1 + offset, -1).astype(np.int32))
        out['hist_weight'].append(w1.astype(np.float32))
        offset += len(r.valid)
    # The extra zero row the absent window entries point at.
    out['obs'].append(np.zeros((1,) + out['obs'][0].shape[1:], obs_dtype))
    out['present'].append(np.zeros((1, out['present'][0].shape[1]), np.uint8))
    return {k: np.concatenate(v) for k, v in out.items()}


def batches(samples, seed):
    rng = np.random.default_rng(seed)
    drawn = list(samples.windows(rng, 32, 0.15, 0.03))
    drawn += list(samples.ticks_batch(rng, 128, 0.15, 0.03))
    drawn += list(samples.windows(rng, 0, fixed=samples.fixed_windows(16, 8)))
    drawn += list(samples.with_length(12).windows(rng, 8))
    return [x.numpy() for x in drawn]


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--data', type=Path, required=True, help='extracted runs (denkf extract)')
    p.add_argument('--runs', nargs='+', default=['*'], help='run directory patterns')
    args = p.parse_args()
    dirs = resolve_runs(args.runs, args.data)
    split = [split_run(r, SHARE) for r in load_runs(dirs, True)]
    parts = {'train': [t for t, _ in split], 'validation': [v for _, v in split]}
    failures = []

    def same(what, a, b):
        if not (a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)):
            failures.append(f'{what}: {a.dtype}{a.shape} against {b.dtype}{b.shape}')

    norm = Normalisation.fit(RunParts(dirs, True, SHARE, 0))
    ref = reference_normalisation(parts['train'])
    fitted = ((norm.state_mean, norm.state_std), (norm.obs_mean[:6], norm.obs_std[:6]),
              (norm.action_mean, norm.action_std))
    for name, pair, ref_pair in zip(('state', 'obs', 'action'), fitted, ref):
        for stat, x, y in zip(('mean', 'std'), pair, ref_pair):
            same(f'normalisation: {name} {stat}', x, y)
    for window, spacing in ((12, 1 / 30), (4, None)):
        for name, part in ((n, i) for i, n in enumerate(parts)):
            runs = parts[name]
            from_disk = Samples(RunParts(dirs, True, SHARE, part), norm, 8, None, window, spacing)
            in_memory = Samples(runs, norm, 8, None, window, spacing)
            what = f'{name} samples (W {window}, spacing {spacing})'
            for key, value in reference_arrays(runs, norm, window, spacing, 0.5).items():
                same(f'{what}: {key}', getattr(from_disk, key), value)
            for i, (a, b) in enumerate(zip(batches(from_disk, 7), batches(in_memory, 7))):
                same(f'{what}: batch array {i}', a, b)
            # The readings in float16 (`obs_storage`): the reference's, and batches that
            # differ from float32's by at most that rounding (2^-11 of the largest value, carried
            # through the window's interpolation), the rest of each batch the same.
            half = Samples(RunParts(dirs, True, SHARE, part), norm, 8, None, window, spacing,
                           obs_storage='float16')
            same(f'{what}: obs in float16', half.obs, reference_arrays(
                runs, norm, window, spacing, 0.5, np.float16)['obs'])
            for i, (a, b) in enumerate(zip(batches(half, 7), batches(from_disk, 7))):
                if a.dtype != b.dtype or a.shape != b.shape:
                    same(f'{what}: float16 batch array {i}', a, b)
                elif np.nanmax(np.abs(a - b), initial=0.0) > 2.0 ** -11 * np.nanmax(
                        np.abs(b), initial=0.0):
                    failures.append(f'{what}: float16 batch array {i}: off by up to '
                                    f'{np.nanmax(np.abs(a - b)):.3g}')
    for f in failures:
        print(f'differs: {f}')
    found = f'{len(failures)} difference(s)' if failures else 'no difference'
    print(f'{len(dirs)} runs: {found} in the normalisation and the samples')
    sys.exit(1 if failures else 0)


if __name__ == '__main__':
    main()
