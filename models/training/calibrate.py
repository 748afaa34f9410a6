"""The filter's inflation and the contact threshold of a model, set on training-side data.

The calibration bags (protocol.py: trainable placements, training rates, pushes, run seeds
3000..) go through `denkf replay --from-bag` with the model: first for each candidate per-second
inflation of the predicted ensemble, keeping the one with the lowest position MAE pooled over
the `C*` bags (manifest `filter`); then, with it, for each candidate window of the contact
score, keeping the window with the best median ROC AUC (push steps vs free-motion steps) on
them, and the threshold is the (1 - rate) quantile of the score over the free-motion steps
(manifest `contact`), pooled and per training rate (`contact.threshold_by_rate`, with the `R*`
bags, a few at every training rate: the score's spread in free motion grows at low rates, so
one threshold flags several times the stated rate at 5 Hz); last, the baselines' inflation (dEKF, DPF on the same modules) the same way
(manifest `filter.estimators`). The node reads all from the manifest. The test bags are never
used here.
"""
import json
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .evaluate import bag_truth, push_labels, read_topics, replay, roc_auc

WINDOWS_S = (0.1, 0.3, 0.6, 1.0)
INFLATIONS_PER_S = (1.0, 10.0, 1e2, 1e3, 1e4, 1e5, 1e6, 1e8, 1e10)
FALSE_ALARM_RATE = 0.01
# The baseline estimators calibrated beside the DEnKF (on the same modules).
BASELINES = ('dekf', 'dpf')


def scores(est: Path, pushes):
    forces = read_topics(est, ['/denkf/virtual_force'])['/denkf/virtual_force']
    stamps = np.array([s for s, _ in forces], dtype=np.int64)
    score = np.array([m.contact_score for _, m in forces])
    active, free = push_labels(stamps, pushes)
    return score[active], score[free]


def calibration_bags(calibration_dir: Path):
    bags = sorted(calibration_dir.glob('C*_*hz.mcap'))
    if not bags:
        raise SystemExit(f'no calibration bags in {calibration_dir} (python -m models.training prepare)')
    return bags


def rate_bags(calibration_dir: Path):
    """The per-rate calibration bags of the protocol (`R*`, prepare.rate_calibration_jobs),
    whatever else lies there; none: no per-rate thresholds (said so); some missing: an error."""
    from .prepare import rate_calibration_jobs
    wanted = [job[0] for job in rate_calibration_jobs(calibration_dir, 0.0)]
    bags = [b for b in wanted if b.is_file()]
    if not bags:
        print(f'no per-rate calibration bags (R*) in {calibration_dir}: one contact threshold '
              'at every rate (python -m models.training prepare makes them)')
    elif len(bags) < len(wanted):
        missing = ', '.join(b.name for b in wanted if not b.is_file())
        raise SystemExit(f'{calibration_dir}: {len(wanted) - len(bags)} of the {len(wanted)} '
                         f'per-rate calibration bags missing ({missing}): python -m '
                         'models.training prepare --sets calibration')
    return bags


def bag_rate(bag: Path) -> float:
    """The rate of a protocol bag from its name (`C03_8hz.mcap` -> 8)."""
    return float(bag.stem.rsplit('_', 1)[1].removesuffix('hz'))


def thresholds_by_rate(per_bag, rate):
    """[{rate_hz, threshold, free_steps, bags}] by ascending rate: the (1 - rate) quantile of the
    free-motion scores of the bags at each rate."""
    out = []
    for hz in sorted({r for r, _, _ in per_bag}):
        neg = np.concatenate([n for r, _, n in per_bag if r == hz])
        out.append({'rate_hz': hz, 'threshold': float(np.quantile(neg, 1.0 - rate)),
                    'free_steps': int(len(neg)), 'bags': sum(r == hz for r, _, _ in per_bag)})
    return out


def inflation_sweep(exe: Path, model_dir: Path, bags, estimator: str, pool, tmp: Path):
    """{inflation per s: pooled position MAE mm} of `estimator` over the bags, one replay each."""
    label = model_dir.name if estimator == 'denkf' else f'{model_dir.name} {estimator}'
    maes = {}
    for inflation in INFLATIONS_PER_S:
        extra = ('-p', f'filter.inflation:={inflation}')
        rows = [r[0] for r in pool.map(
            lambda bag: replay(exe, bag, model_dir, estimator, tmp, extra=extra), bags)]
        n = sum(r['matched'] for r in rows)
        maes[inflation] = sum(r['pos_mae_mm'] * r['matched'] for r in rows) / n
        print(f'{label}: inflation {inflation:g}/s: position MAE {maes[inflation]:.2f} mm')
    return maes


def sweep_text(maes):
    return ', '.join(f'{k:g}/s: {v:.2f} mm' for k, v in maes.items())


def calibrate(exe: Path, model_dir: Path, calibration_dir: Path, rate=FALSE_ALARM_RATE, jobs=2,
              baselines=True, contact_only=False):
    """The DEnKF's inflation and contact threshold, then (with `baselines`) the baselines'
    inflation; for modules trained end to end through a baseline (manifest
    `training.trained_through`) only that baseline's inflation (`calibrate_own_filter`).
    `contact_only`: the contact block alone, with the manifest's inflation (its `filter` block
    kept)."""
    trained = json.loads((model_dir / 'manifest.json').read_text())['training'].get(
        'trained_through', 'denkf')
    if trained in BASELINES:
        return calibrate_own_filter(exe, model_dir, calibration_dir, trained, jobs)
    bags = calibration_bags(calibration_dir)
    rated = rate_bags(calibration_dir)
    truths = {b: bag_truth(b)[1] for b in bags}
    manifest_path = model_dir / 'manifest.json'
    manifest = json.loads(manifest_path.read_text())
    if contact_only and 'filter' not in manifest:
        raise SystemExit(f'{model_dir}: no filter block to keep (calibrate it in full first)')
    if not contact_only:
        manifest.pop('filter', None)
    manifest_path.write_text(json.dumps(manifest, indent=2) + '\n')
    best = None
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(jobs) as pool:
        if contact_only:
            inflation = manifest['filter']['inflation_per_s']
        else:
            maes = inflation_sweep(exe, model_dir, bags, 'denkf', pool, Path(tmp))
            inflation = min(maes, key=maes.get)
        for window in WINDOWS_S:
            pos, neg, aucs = [], [], []
            extra = ('-p', f'virtual_force.contact_window:={window}',
                     '-p', f'filter.inflation:={inflation}')
            runs = pool.map(
                lambda bag: replay(exe, bag, model_dir, 'denkf', Path(tmp), extra=extra)[1], bags)
            per_bag = []
            for bag, est in zip(bags, runs):
                p, n = scores(est, truths[bag])
                est.unlink()
                per_bag.append((bag_rate(bag), p, n))
                auc = roc_auc(p, n)
                if auc is not None:
                    aucs.append(auc)
            median = float(np.median(aucs)) if aucs else 0.0
            print(f'{model_dir.name}: window {window} s: ROC AUC median {median:.3f} '
                  f'(min {min(aucs) if aucs else float("nan"):.3f}) over {len(aucs)} bags')
            if best is None or median > best[1]:
                best = (window, median, per_bag)
        window, median, per_bag = best
        extra = ('-p', f'virtual_force.contact_window:={window}',
                 '-p', f'filter.inflation:={inflation}')
        runs = pool.map(
            lambda bag: replay(exe, bag, model_dir, 'denkf', Path(tmp), extra=extra)[1], rated)
        for bag, est in zip(rated, runs):
            p, n = scores(est, bag_truth(bag)[1])
            est.unlink()
            per_bag.append((bag_rate(bag), p, n))
    pos = np.concatenate([p for _, p, _ in per_bag])
    neg = np.concatenate([n for _, _, n in per_bag])
    threshold = float(np.quantile(neg, 1.0 - rate))
    by_rate = thresholds_by_rate(per_bag, rate) if rated else []
    for r in by_rate:
        print(f'{model_dir.name}: contact threshold at {r["rate_hz"]:g} Hz: {r["threshold"]:.3f} '
              f'({r["free_steps"]} free-motion steps, {r["bags"]} bags)')
    if not contact_only:
        manifest['filter'] = {
            'inflation_per_s': inflation,
            'calibration': (f'{len(bags)} bags {calibration_dir.name}/C*.mcap (trainable '
                            f'placements, pushes, run seeds 3000..): the lowest pooled position '
                            f'MAE of ' + sweep_text(maes)),
        }
    per_rate_text = (f'; per training rate, the same percentile at that rate ({len(rated)} more '
                     f'bags {calibration_dir.name}/R*.mcap, seeds 3200.., and the C* bags at '
                     f'that rate)' if by_rate else '')
    manifest['contact'] = {
        'threshold': threshold,
        'window_s': window,
        'false_alarm_rate': rate,
        **({'threshold_by_rate': [{'rate_hz': r['rate_hz'], 'threshold': r['threshold']}
                                  for r in by_rate]} if by_rate else {}),
        'calibration': (f'{len(bags)} bags {calibration_dir.name}/C*.mcap (trainable placements, '
                        f'pushes, run seeds 3000..): window with the best median ROC AUC '
                        f'({median:.3f}) of {list(WINDOWS_S)} s; threshold the '
                        f'{100 * (1 - rate):.0f}th percentile of the score on {len(neg)} '
                        f'free-motion steps of every calibration bag; '
                        f'{100 * float((pos > threshold).mean()):.1f}% of {len(pos)} push steps '
                        f'above it' + per_rate_text),
    }
    manifest_path.write_text(json.dumps(manifest, indent=2) + '\n')
    print(f'{model_dir.name}: inflation {inflation:g}/s, contact threshold {threshold:.3f} '
          f'(window {window} s)')
    if baselines and not contact_only:
        calibrate_baselines(exe, model_dir, calibration_dir, jobs)
    return manifest['filter'], manifest['contact'], None if contact_only else maes[inflation]


def calibrate_own_filter(exe: Path, model_dir: Path, calibration_dir: Path, estimator, jobs=2):
    """Modules trained through `estimator` (a baseline): its inflation as the DEnKF's is chosen
    (manifest `filter.estimators.<estimator>`). The DEnKF's own entry is 1/s (no inflation), said
    so: the modules were not trained for it. No contact calibration: the node's defaults.
    Returns as `calibrate`: (the manifest's `filter`, no contact block, no DEnKF MAE)."""
    manifest_path = model_dir / 'manifest.json'
    manifest = json.loads(manifest_path.read_text())
    manifest['filter'] = {'inflation_per_s': 1.0,
                          'calibration': f'none: the modules were trained through the {estimator}'}
    manifest_path.write_text(json.dumps(manifest, indent=2) + '\n')
    manifest['filter']['estimators'] = calibrate_baselines(exe, model_dir, calibration_dir, jobs,
                                                           (estimator,))
    return manifest['filter'], None, None


def calibrate_baselines(exe: Path, model_dir: Path, calibration_dir: Path, jobs=2,
                        estimators=BASELINES):
    """The baselines' inflation on the model's modules, chosen as the DEnKF's is (the lowest
    pooled position MAE on the calibration bags, E = 32), into the manifest's
    `filter.estimators.<name>`; the DEnKF's own calibration is left as it is."""
    bags = calibration_bags(calibration_dir)
    manifest_path = model_dir / 'manifest.json'
    manifest = json.loads(manifest_path.read_text())
    if 'filter' not in manifest:
        raise SystemExit(f'{model_dir}: calibrate the DEnKF first (no filter block)')
    manifest['filter'].pop('estimators', None)
    manifest_path.write_text(json.dumps(manifest, indent=2) + '\n')
    chosen = {}
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(jobs) as pool:
        for estimator in estimators:
            maes = inflation_sweep(exe, model_dir, bags, estimator, pool, Path(tmp))
            best = min(maes, key=maes.get)
            chosen[estimator] = {
                'inflation_per_s': best,
                'calibration': (f'{len(bags)} bags {calibration_dir.name}/C*.mcap, E = 32: the '
                                'lowest pooled position MAE of ' + sweep_text(maes)),
            }
    manifest['filter']['estimators'] = chosen
    manifest_path.write_text(json.dumps(manifest, indent=2) + '\n')
    return chosen
