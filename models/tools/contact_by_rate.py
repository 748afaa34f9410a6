"""The contact flag per rate on training-side data: false alarms, pushes flagged and ROC AUC of
`contact_score` at each rate, for a model as calibrated and for variants of its params.

The calibration bags (`prepare`) run at 6-45 Hz; a threshold set on them is checked here at the
rates a user may run, on bags of trainable placements with run seeds from 3100 (the
calibration range, 3000..4999, never trained or tested on), simulated once into `--bags`:

    .venv/bin/python models/tools/contact_by_rate.py --model models/denkf-pe-te-timed \
        --rates 5 8 15 30 50 --per-rate 3 \
        --variant "one threshold=virtual_force.contact_threshold:=2.46"

A variant is `LABEL=KEY:=VALUE[,KEY:=VALUE...]` (params of `denkf replay`); its flags use the
model's threshold unless its params set one.
"""
import argparse
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from models.training.evaluate import bag_truth, contact_figures, replay  # noqa: E402
from models.training.prepare import rate_bag_jobs, sim  # noqa: E402

EXE = ROOT / 'target' / 'release' / 'denkf'
SEED_BASE = 3100


def check_bags(out: Path, rates, per_rate, seconds):
    """`per_rate` bags at each rate, trainable placements drawn with the seed base."""
    out.mkdir(parents=True, exist_ok=True)
    jobs = rate_bag_jobs(out, rates, per_rate, SEED_BASE, seconds)
    for job in jobs:
        if not job[0].is_file():
            sim(EXE, *job)
    return [(job[0], job[1]) for job in jobs]


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--model', type=Path, required=True)
    ap.add_argument('--rates', type=float, nargs='+', default=[5, 8, 15, 30, 50])
    ap.add_argument('--per-rate', type=int, default=3)
    ap.add_argument('--seconds', type=float, default=120)
    ap.add_argument('--bags', type=Path, default=ROOT / 'out' / 'data' / 'contact_by_rate')
    ap.add_argument('--variant', action='append', default=[])
    ap.add_argument('--jobs', type=int, default=2)
    args = ap.parse_args()
    rates = [int(r) if float(r).is_integer() else r for r in args.rates]
    bags = check_bags(args.bags, rates, args.per_rate, args.seconds)
    variants = [('as calibrated', ())]
    for v in args.variant:
        label, params = v.split('=', 1)
        extra = []
        for p in params.split(','):
            extra += ['-p', p]
        variants.append((label, tuple(extra)))
    truths = {bag: bag_truth(bag)[1] for bag, _ in bags}
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.jobs) as pool:
        def one(job):
            (bag, rate), (label, extra) = job
            _, est = replay(EXE, bag, args.model, 'denkf', Path(tmp), extra, f'-{abs(hash(label))}')
            figures = contact_figures(est, truths[bag], rate)
            est.unlink()
            return label, rate, figures
        results = list(pool.map(one, [(b, v) for v in variants for b in bags]))
    print(f'{args.model.name}: per rate, {args.per_rate} bags of {args.seconds:g} s each '
          f'(seeds {SEED_BASE}..)')
    print('| variant | rate | free-motion steps flagged | pushes flagged | ROC AUC min / median |')
    print('|---|---|---|---|---|')
    for label, _ in variants:
        for rate in rates:
            c = [f for lab, r, f in results if lab == label and r == rate]
            free = sum(f['free_steps'] for f in c)
            fa = sum(f['false_alarm_share'] * f['free_steps'] for f in c) / free
            pushes = sum(f['pushes'] for f in c)
            flagged = sum(f['pushes_flagged'] for f in c)
            aucs = [f['auc_contact_score'] for f in c if f['auc_contact_score'] is not None]
            print(f'| {label} | {rate} Hz | {100 * fa:.2f}% | {flagged} of {pushes} | '
                  f'{min(aucs):.3f} / {np.median(aucs):.3f} |')


if __name__ == '__main__':
    main()
