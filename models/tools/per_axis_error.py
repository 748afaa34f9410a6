#!/usr/bin/env python3
"""The node's position MAE (the mean Euclidean distance) beside the per-axis mean absolute error
of the same estimates, on the held-out test bags: the second is what a per-element
`mean(abs(estimate - truth))` reports, so figures from elsewhere can be compared in one measure.

    .venv/bin/python models/tools/per_axis_error.py models/denkf-pe-te-bands

Each test bag is replayed by the node (`denkf replay --from-bag`, E = 32, seed 0, the shipped
params) and every estimate on `/denkf/pose` is compared with `/sim/tip_pose_true` interpolated
at its stamp; the figures are pooled over the bags of each of evaluate's conditions, weighted by
their estimates, in mm and as % of each bag's tip RMS spread.
"""
import argparse
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from models.training.__main__ import denkf_binary  # noqa: E402
from models.training.evaluate import CONDITIONS, bag_truth, replay, test_bags  # noqa: E402
from models.tools.rate_floor import poses  # noqa: E402


def stamped(topic_poses):
    """(stamps ns, positions mm [N, 3]) in stamp order of `poses`' {stamp ns: position mm}."""
    stamps = np.array(sorted(topic_poses))
    return stamps.astype(float), np.array([topic_poses[t] for t in stamps])


def errors_mm(estimates: Path, bag: Path):
    """Each estimate's position error (mm, 3 axes) against the true tip at its stamp."""
    return errors_at(*stamped(poses(estimates, '/denkf/pose')), bag)


def errors_at(t_est, p_est, bag: Path):
    """The position errors (mm, 3 axes) of estimates `p_est` (mm) at stamps `t_est` (ns) against
    the bag's true tip interpolated at them (estimates outside its span left out)."""
    t_true, p_true = stamped(poses(bag, '/sim/tip_pose_true'))
    inside = (t_est >= t_true[0]) & (t_est <= t_true[-1])
    truth = np.stack([np.interp(t_est[inside], t_true, p_true[:, k]) for k in range(3)], axis=1)
    return p_est[inside] - truth


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('model', type=Path, help='model directory')
    ap.add_argument('--test', type=Path, default=ROOT / 'out' / 'data' / 'test')
    ap.add_argument('--jobs', type=int, default=2)
    args = ap.parse_args()
    exe = denkf_binary()

    def one(case, tmp):
        bag, _, rate = case
        _, estimates = replay(exe, bag, args.model, 'denkf', tmp)
        e = errors_mm(estimates, bag)
        estimates.unlink()
        return bag_row(bag, rate, e)

    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(lambda c: one(c, Path(tmp)), test_bags(args.test)))
    report(args.model.name, rows)


def bag_row(bag: Path, rate_hz, e):
    """One test bag's figures from its estimates' errors `e` [N, 3] (mm)."""
    return {'rate_hz': rate_hz, 'n': len(e), 'spread': bag_truth(bag)[0],
            'euclidean': float(np.linalg.norm(e, axis=1).mean()),
            'per_axis': float(np.abs(e).mean())}


def report(name, rows, conditions=CONDITIONS):
    """Prints the Euclidean and per-axis MAE of `bag_row`s pooled per condition (`(name, keep
    row)` pairs; weighted by their estimates, mm and % of each bag's tip RMS spread); returns
    them per condition."""
    out = {}
    for condition, keep in conditions:
        rs = [r for r in rows if keep(r)]
        n = sum(r['n'] for r in rs)
        mm = {k: sum(r[k] * r['n'] for r in rs) / n for k in ('euclidean', 'per_axis')}
        pct = {k: sum(100 * r[k] / r['spread'] * r['n'] for r in rs) / n for k in mm}
        out[condition] = {'bags': len(rs), 'mm': mm, 'pct_spread': pct}
        print(f'{name} {condition} ({len(rs)} bags): Euclidean {mm["euclidean"]:.2f} mm '
              f'({pct["euclidean"]:.2f}%), per axis {mm["per_axis"]:.2f} mm '
              f'({pct["per_axis"]:.2f}%)', flush=True)
    return out


if __name__ == '__main__':
    main()
