"""Command line of the training pipeline: prepare | train | export | calibrate | all | evaluate.

    .venv/bin/python -m models.training prepare [--out out]   # the protocol's bags and arrays
    .venv/bin/python -m models.training train --config models/training/configs/denkf-pe-te.json
    .venv/bin/python -m models.training export --checkpoint out/train/denkf-pe-te/checkpoint.pt \\
        --out models/denkf-pe-te
    .venv/bin/python -m models.training calibrate --model models/denkf-pe-te  # inflation, contact threshold
    .venv/bin/python -m models.training all       # the shipped models: train, export, calibrate
    .venv/bin/python -m models.training evaluate  # models/ABLATION.md, measured by the node in replay
"""
import argparse
import os
import subprocess
import sys
from pathlib import Path

from .protocol import DATA_SETS


ROOT = Path(__file__).resolve().parents[2]
# In order: denkf-pe-te-timed continues from the exported denkf-pe-te, and
# denkf-pe-te-timed-more-data from it, denkf-pe-te-timed-more-steps from that, and
# denkf-pe-te-timed-rate-weighted from that, denkf-pe-te-timed-rate-weighted-2 from that,
# denkf-pe-te-timed-more-runs from that, denkf-pe-te-timed-more-runs-2 from that,
# denkf-pe-te-timed-more-runs-3 from that, denkf-pe-te-timed-more-runs-4 from that,
# denkf-pe-te-timed-more-runs-5 from that, denkf-pe-te-timed-more-runs-6 from that,
# denkf-pe-te-timed-more-runs-7 from that, denkf-pe-te-timed-more-runs-8 from that,
# denkf-pe-te-timed-more-runs-9 from that, denkf-pe-te-timed-more-runs-10 from that,
# denkf-pe-te-timed-more-runs-11 from that, denkf-pe-te-timed-more-runs-13 from that,
# denkf-pe-te-timed-more-runs-14 from that, denkf-pe-te-timed-less-dropout-15 from that,
# denkf-pe-te-timed-less-dropout-16 from that and denkf-pe-te-timed-less-dropout-17 from that,
# and the bands of the default rate-band set (models/denkf-pe-te-bands, whose bands.json is
# not trained) from -17, the high band's second round from its first (`init_from: {model}`,
# the last four `{config}`; the last nineteen need `prepare
# --extra-train-bags`: the first of them reads Q000-Q479, the next seven Q000-Q959, the next
# Q000-Q1919, the next Q000-Q3839, the next Q000-Q5039, the next Q000-Q7439, the last four all
# 8640 of `--extra-train-bags 8640`).
SHIPPED = ('denkf-fix', 'denkf-pe', 'denkf-pe-te', 'denkf-pe-te-timed', 'denkf-pe-te-timed-more-data',
           'denkf-pe-te-timed-more-steps', 'denkf-pe-te-timed-rate-weighted',
           'denkf-pe-te-timed-rate-weighted-2', 'denkf-pe-te-timed-more-runs',
           'denkf-pe-te-timed-more-runs-2', 'denkf-pe-te-timed-more-runs-3',
           'denkf-pe-te-timed-more-runs-4', 'denkf-pe-te-timed-more-runs-5',
           'denkf-pe-te-timed-more-runs-6', 'denkf-pe-te-timed-more-runs-7',
           'denkf-pe-te-timed-more-runs-8', 'denkf-pe-te-timed-more-runs-9',
           'denkf-pe-te-timed-more-runs-10', 'denkf-pe-te-timed-more-runs-11',
           'denkf-pe-te-timed-more-runs-13', 'denkf-pe-te-timed-more-runs-14',
           'denkf-pe-te-timed-less-dropout-15', 'denkf-pe-te-timed-less-dropout-16',
           'denkf-pe-te-timed-less-dropout-17', 'denkf-pe-te-timed-band-5-25-dropout',
           'denkf-pe-te-timed-band-25-50-dropout', 'denkf-pe-te-timed-band-25-50-dropout-2')
# Trained end to end from the shipped denkf-pe-te's modules (`init_from: {model}`): the paper's
# baselines and the DEnKF given the same treatment.
END_TO_END = ('dekf-pe-te', 'dpf-pe-te', 'denkf-pe-te-e2e')


def denkf_binary():
    """The node's binary the replays run: `DENKF_EXE` when set (e.g. a copy, so that the tree
    can be rebuilt while a long evaluation runs), else the release build (built when missing)."""
    if os.environ.get('DENKF_EXE'):
        exe = Path(os.environ['DENKF_EXE'])
        if not exe.is_file():
            raise SystemExit(f'DENKF_EXE={exe}: no such file')
        return exe
    exe = ROOT / 'target' / 'release' / 'denkf'
    if not exe.is_file():
        subprocess.run(['cargo', 'build', '--release', '--quiet'], cwd=ROOT, check=True)
    return exe


def ship_best(run_dir: Path, model_dir: Path, calibration: Path):
    """Exports and calibrates both checkpoints of a run (before and after the end-to-end stage)
    and ships the one the node, on the calibration bags, finds the more accurate."""
    import shutil
    import tempfile

    from .calibrate import calibrate, calibrate_baselines
    from .export import export
    candidates = [run_dir / 'checkpoint-modular.pt', run_dir / 'checkpoint.pt']
    best = None
    with tempfile.TemporaryDirectory() as tmp:
        for k, checkpoint in enumerate(c for c in candidates if c.is_file()):
            out = Path(tmp) / f'{k}' / model_dir.name
            export(checkpoint, out)
            mae = calibrate(denkf_binary(), out, calibration, baselines=False)[2]
            print(f'{model_dir.name}: {checkpoint.name}: {mae:.2f} mm on the calibration bags')
            if best is None or mae < best[0]:
                best = (mae, checkpoint, out)
        # The baselines (dEKF, DPF) are calibrated on the shipped modules only.
        calibrate_baselines(denkf_binary(), best[2], calibration)
        model_dir.mkdir(parents=True, exist_ok=True)
        for f in best[2].iterdir():
            shutil.copyfile(f, model_dir / f.name)
    print(f'{model_dir.name}: shipped {best[1].name} ({best[0]:.2f} mm)')


def ship_end_to_end(run_dir: Path, model_dir: Path, calibration: Path):
    """Exports a run's end-to-end checkpoint and calibrates it for the filter it was trained
    through (its start, the shipped modules, is shipped already)."""
    from .calibrate import calibrate
    from .export import export
    export(run_dir / 'checkpoint.pt', model_dir)
    calibrate(denkf_binary(), model_dir, calibration, baselines=False)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m models.training', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest='command', required=True)
    p = sub.add_parser('prepare', help='simulate the data sets and extract their arrays')
    p.add_argument('--out', type=Path, default=ROOT / 'out')
    p.add_argument('--train-bags', type=int, default=64)
    p.add_argument('--extra-train-bags', type=int, default=0,
                   help='more push runs beyond --train-bags (Q*, seeds from 20000)')
    p.add_argument('--free-motion-bags', type=int, default=0,
                   help='extra free-motion runs for the free-motion model (F*)')
    p.add_argument('--train-seconds', type=float, default=120)
    p.add_argument('--test-seconds', type=float, default=120)
    p.add_argument('--jobs', type=int, default=2)
    p.add_argument('--sets', nargs='+', default=list(DATA_SETS), choices=DATA_SETS,
                   help='which data sets to simulate (default: all); test and calibration are '
                        'what evaluating or calibrating a shipped model needs')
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
    p = sub.add_parser('calibrate', help="set a model's contact threshold on the calibration bags")
    p.add_argument('--model', type=Path, required=True)
    p.add_argument('--calibration', type=Path, default=ROOT / 'out' / 'data' / 'calibration')
    p.add_argument('--baselines-only', action='store_true',
                   help="only the baselines' inflation (dEKF, DPF), the DEnKF's calibration kept")
    p.add_argument('--contact-only', action='store_true',
                   help="only the contact block (window, threshold), the manifest's inflation kept")
    p.add_argument('--no-baselines', action='store_true',
                   help="the DEnKF's inflation and contact block only, not the baselines' "
                        '(a candidate compared with others on the calibration bags)')
    for name in ('evaluate', 'ablation'):
        p = sub.add_parser(name, help='the evaluation table and plot on the held-out bags, '
                           'measured by `denkf replay`' + (' (alias of evaluate)' if name == 'ablation' else ''))
        p.add_argument('--test', type=Path, default=ROOT / 'out' / 'data' / 'test')
        p.add_argument('--models', type=Path, default=ROOT / 'models')
        p.add_argument('--out', type=Path, default=ROOT / 'models' / 'ABLATION.md')
        p.add_argument('--jobs', type=int, default=2)
        p.add_argument('--keep', type=Path, default=ROOT / 'out' / 'evaluation',
                       help='where the replays write their summaries')
        p.add_argument('--only', nargs='+', metavar='LABEL',
                       help='replay only these rows (estimator labels of evaluate.py), keeping '
                            "the others' from the previous report (--out's .json)")
    args = ap.parse_args(argv)

    if args.command == 'prepare':
        from .prepare import prepare
        prepare(denkf_binary(), args.out, args.train_bags, args.train_seconds, args.test_seconds,
                args.jobs, args.free_motion_bags, args.sets, args.extra_train_bags)
    elif args.command == 'train':
        from .train import train
        train(args.config, args.data, args.out, args.resume, args.threads)
    elif args.command == 'export':
        from .export import export
        export(args.checkpoint, args.out)
    elif args.command == 'calibrate':
        from .calibrate import calibrate, calibrate_baselines
        if args.baselines_only:
            calibrate_baselines(denkf_binary(), args.model, args.calibration)
        else:
            calibrate(denkf_binary(), args.model, args.calibration,
                      baselines=not args.no_baselines, contact_only=args.contact_only)
    elif args.command == 'all':
        from .calibrate import calibrate
        from .export import export
        from .train import train
        calibration = args.data.parents[1] / 'data' / 'calibration'
        for name in SHIPPED:
            config = ROOT / 'models' / 'training' / 'configs' / f'{name}.json'
            train(config, args.data, args.out, args.resume, args.threads)
            ship_best(args.out / name, args.models / name, calibration)
        for name in END_TO_END:
            config = ROOT / 'models' / 'training' / 'configs' / f'{name}.json'
            train(config, args.data, args.out, args.resume, args.threads)
            ship_end_to_end(args.out / name, args.models / name, calibration)
    elif args.command in ('evaluate', 'ablation'):
        from .evaluate import evaluate
        evaluate(args.test, args.models, args.out, denkf_binary(), args.jobs, args.keep,
                 args.only)
    return 0


if __name__ == '__main__':
    sys.exit(main())
