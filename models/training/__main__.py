"""Command line of the training pipeline: prepare | train | export | ablation | smoke.

    .venv/bin/python -m models.training prepare [--out out]
    .venv/bin/python -m models.training train --config models/training/configs/denkf-pe-te.json
    .venv/bin/python -m models.training export --checkpoint out/train/denkf-pe-te/checkpoint.pt \\
        --out models/denkf-pe-te
    .venv/bin/python -m models.training all      # the three shipped models, trained and exported
    .venv/bin/python -m models.training ablation # the results table, by the node in replay
"""
import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ('denkf-fix', 'denkf-pe', 'denkf-pe-te')


def denkf_binary():
    exe = ROOT / 'target' / 'release' / 'denkf'
    if not exe.is_file():
        subprocess.run(['cargo', 'build', '--release', '--quiet'], cwd=ROOT, check=True)
    return exe


def prepare(out: Path, train_seconds: float, test_seconds: float):
    """Simulated data sets (training and held-out) and their per-tick arrays."""
    exe = denkf_binary()
    sets = (('train', train_seconds, 1000), ('test', test_seconds, 5000))
    for split, seconds, seed_base in sets:
        bags = out / 'data' / split
        subprocess.run([str(exe), 'datasets', '--out', str(bags), '--duration', str(seconds),
                        '--seed-base', str(seed_base)], check=True)
        subprocess.run([str(exe), 'extract', *map(str, sorted(bags.glob('*.mcap'))),
                        '--from-bag', '--out', str(out / 'arrays' / split)], check=True)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m models.training', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest='command', required=True)
    p = sub.add_parser('prepare', help='simulate the data sets and extract their arrays')
    p.add_argument('--out', type=Path, default=ROOT / 'out')
    p.add_argument('--train-seconds', type=float, default=600)
    p.add_argument('--test-seconds', type=float, default=120)
    p = sub.add_parser('train', help='train one model from a config')
    p.add_argument('--config', type=Path, required=True)
    p.add_argument('--data', type=Path, default=ROOT / 'out' / 'arrays' / 'train',
                   help='directory of `denkf extract` runs')
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'train')
    p.add_argument('--resume', action='store_true', help='continue from the checkpoint')
    p.add_argument('--threads', type=int, default=1,
                   help='torch threads (1 is fastest on a loaded 2-core machine)')
    p = sub.add_parser('export', help='export a checkpoint to ONNX + manifest, check parity')
    p.add_argument('--checkpoint', type=Path, required=True)
    p.add_argument('--out', type=Path, required=True)
    p = sub.add_parser('all', help='train and export the shipped models')
    p.add_argument('--data', type=Path, default=ROOT / 'out' / 'arrays' / 'train')
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'train')
    p.add_argument('--models', type=Path, default=ROOT / 'models')
    p.add_argument('--resume', action='store_true')
    p.add_argument('--threads', type=int, default=1,
                   help='torch threads (1 is fastest on a loaded 2-core machine)')
    p = sub.add_parser('ablation', help='the results table, measured by `denkf replay`')
    p.add_argument('--test', type=Path, default=ROOT / 'out' / 'data' / 'test')
    p.add_argument('--models', type=Path, default=ROOT / 'models')
    p.add_argument('--out', type=Path, default=ROOT / 'models' / 'ABLATION.md')
    p.add_argument('--jobs', type=int, default=2)
    args = ap.parse_args(argv)

    if args.command == 'prepare':
        prepare(args.out, args.train_seconds, args.test_seconds)
    elif args.command == 'train':
        from .train import train
        train(args.config, args.data, args.out, args.resume, args.threads)
    elif args.command == 'export':
        from .export import export
        export(args.checkpoint, args.out)
    elif args.command == 'all':
        from .export import export
        from .train import train
        for name in SHIPPED:
            config = ROOT / 'models' / 'training' / 'configs' / f'{name}.json'
            train(config, args.data, args.out, args.resume, args.threads)
            export(args.out / name / 'checkpoint.pt', args.models / name)
    elif args.command == 'ablation':
        from .ablation import ablation
        ablation(args.test, args.models, args.out, denkf_binary(), args.jobs)
    return 0


if __name__ == '__main__':
    sys.exit(main())
