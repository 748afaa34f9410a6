"""The evaluation of the protocol (protocol.py), measured by the node: every held-out test bag
goes through `denkf replay BAG --from-bag` with each estimator, and the figures come from the
node's summaries and its estimates bag, never from the training code.

Per bag: position MAE (mm, against /sim/tip_pose_true, from the replay summary) and as a share
of the tip's RMS spread (the RMS distance of the true tip positions from their mean over the
bag), orientation MAE (rad); for the DEnKF models the contact figures against the pushes'
ground truth (/sim/push_wrench): ROC AUC of `contact_score` (and of the paper's delta, and of
the smoothed correction norm, for comparison) with push steps as positives and free-motion
steps (not within 0.5 s after a push) as negatives, the share of pushes flagged while they act,
the detection delay, and the share of free-motion steps flagged.
"""
import json
import math
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import protocol, rate_bands

ROOT = Path(__file__).resolve().parents[2]
SEED = 0
AFTER_PUSH_S = 0.5
# denkf-pe-te-timed-more-runs-8's sensor steps after denkf-pe-te-timed-more-runs-2's, all on the
# same 1920 push runs.
STEPS_TO_MORE_RUNS_8 = '2 x 24000 + 30000 + 45000 + 2 x 40000 more'
# The rounds on more push runs after denkf-pe-te-timed-more-runs-8, oldest first: each one's
# sensor steps and runs, added to the round before it.
ROUNDS_ON_MORE_RUNS = (
    ('denkf-pe-te-timed-more-runs-9', '20000 more on 2880 push runs'),
    ('denkf-pe-te-timed-more-runs-10', '25000 more on 4800'),
    ('denkf-pe-te-timed-more-runs-11', '22000 more on 6000'),
    ('denkf-pe-te-timed-more-runs-13', '30000 more on 8400'),
    ('denkf-pe-te-timed-more-runs-14', '25000 more on 9600'),
    ('denkf-pe-te-timed-less-dropout-15', '25000 more with a third of the IMU drop-outs'),
    ('denkf-pe-te-timed-less-dropout-16', '25000 more with a third of those'),
    ('denkf-pe-te-timed-less-dropout-17', '25000 more with a third of those again'),
)


def cumulative_rounds(first, rounds):
    """(model, steps so far) of each of `rounds` after `first` (the steps so far before them),
    newest first."""
    out, steps = [], first
    for model, more in rounds:
        steps = f'{steps}, then {more}'
        out.append((model, steps))
    return tuple(reversed(out))


# The rounds of more sensor steps from denkf-pe-te-timed-rate-weighted-2 (2 x 12000 steps on
# 1440 then 1920 push runs, then the steps given), newest first; the default's bands start from
# the newest.
MORE_RUNS_ROUNDS = (
    *cumulative_rounds(STEPS_TO_MORE_RUNS_8, ROUNDS_ON_MORE_RUNS),
    ('denkf-pe-te-timed-more-runs-8', STEPS_TO_MORE_RUNS_8),
    ('denkf-pe-te-timed-more-runs-7', '2 x 24000 + 30000 + 45000 + 40000 more'),
    ('denkf-pe-te-timed-more-runs-6', '2 x 24000 + 30000 + 45000 more'),
    ('denkf-pe-te-timed-more-runs-5', '2 x 24000 + 30000 more'),
    ('denkf-pe-te-timed-more-runs-4', '2 x 24000 more'),
    ('denkf-pe-te-timed-more-runs-3', '24000 more'),
    ('denkf-pe-te-timed-more-runs-2', None),
)


def more_runs_row(model, steps, mode):
    """The ESTIMATORS row of one of MORE_RUNS_ROUNDS: the filter (`denkf`) or its sensor alone."""
    prefix = 'DEnKF-PE+TE, the sensor' if mode == 'denkf' else 'sensor model alone, that'
    then = f', then {steps}' if steps else ''
    return (f'{prefix} of denkf-pe-te-timed-rate-weighted-2 2 x 12000 steps more on 1440 then '
            f'1920 push runs{then} ({model})', model, mode, ())


# The default params' model_dir (src/params.rs): a rate-band set, the row first.
DEFAULT_MODEL = 'denkf-pe-te-bands'
# Its bands, each the newest of MORE_RUNS_ROUNDS with its sensor trained on the band's rates.
BANDS_LABEL = ('a model per rate band, the sensor of denkf-pe-te-timed-less-dropout-17 trained more '
               'on the band\'s push runs only: denkf-pe-te-timed-band-5-25-dropout (25000 steps) '
               'below 25 Hz, denkf-pe-te-timed-band-25-50-dropout-2 (2 x 25000) from 25 Hz')

# (label, model directory name, estimator, extra params)
ESTIMATORS = (
    (f'DEnKF-PE+TE, {BANDS_LABEL} ({DEFAULT_MODEL}, the default)', DEFAULT_MODEL, 'denkf', ()),
    *(more_runs_row(model, steps, 'denkf') for model, steps in MORE_RUNS_ROUNDS),
    ('DEnKF-PE+TE, window fixed in time, sensor on twice the data, 16000 + 2 x 12000 steps more, '
     'the error weighted per rate (denkf-pe-te-timed-rate-weighted-2)',
     'denkf-pe-te-timed-rate-weighted-2', 'denkf', ()),
    ('DEnKF-PE+TE, window fixed in time, sensor on twice the data, 16000 + 12000 steps more, '
     'the error weighted per rate (denkf-pe-te-timed-rate-weighted)',
     'denkf-pe-te-timed-rate-weighted', 'denkf', ()),
    ('DEnKF-PE+TE, window fixed in time, sensor on twice the data, 16000 steps more '
     '(denkf-pe-te-timed-more-steps)', 'denkf-pe-te-timed-more-steps', 'denkf', ()),
    ('DEnKF-PE+TE, window fixed in time, sensor on twice the data (denkf-pe-te-timed-more-data)',
     'denkf-pe-te-timed-more-data', 'denkf', ()),
    ('DEnKF-PE+TE, window fixed in time (denkf-pe-te-timed)', 'denkf-pe-te-timed', 'denkf', ()),
    ('DEnKF-PE+TE', 'denkf-pe-te', 'denkf', ()),
    ('DEnKF-PE', 'denkf-pe', 'denkf', ()),
    ('DEnKF-Fix', 'denkf-fix', 'denkf', ()),
    ('dEKF (PE+TE modules)', 'denkf-pe-te', 'dekf', ()),
    ('DPF, 32 particles (PE+TE modules)', 'denkf-pe-te', 'dpf', ()),
    ('DPF, 256 particles (PE+TE modules)', 'denkf-pe-te', 'dpf',
     ('-p', 'filter.ensemble_size:=256')),
    ('dEKF, trained end to end (dekf-pe-te)', 'dekf-pe-te', 'dekf', ()),
    ('DPF, 32 particles, trained end to end (dpf-pe-te)', 'dpf-pe-te', 'dpf', ()),
    ('DPF, 256 particles, trained end to end (dpf-pe-te)', 'dpf-pe-te', 'dpf',
     ('-p', 'filter.ensemble_size:=256')),
    ('DEnKF, trained end to end as the baselines (denkf-pe-te-e2e)', 'denkf-pe-te-e2e', 'denkf',
     ()),
    ('sensor model alone, window fixed in time, twice the data (denkf-pe-te-timed-more-data)',
     'denkf-pe-te-timed-more-data', 'sensor_only', ()),
    ('sensor model alone, window fixed in time, twice the data, 16000 steps more '
     '(denkf-pe-te-timed-more-steps)', 'denkf-pe-te-timed-more-steps', 'sensor_only', ()),
    ('sensor model alone, window fixed in time, twice the data, 16000 + 12000 steps more, the '
     'error weighted per rate (denkf-pe-te-timed-rate-weighted)', 'denkf-pe-te-timed-rate-weighted',
     'sensor_only', ()),
    ('sensor model alone, window fixed in time, twice the data, 16000 + 2 x 12000 steps more, the '
     'error weighted per rate (denkf-pe-te-timed-rate-weighted-2)',
     'denkf-pe-te-timed-rate-weighted-2', 'sensor_only', ()),
    *(more_runs_row(model, steps, 'sensor_only') for model, steps in reversed(MORE_RUNS_ROUNDS)),
    (f'sensor model alone, {BANDS_LABEL} ({DEFAULT_MODEL})', DEFAULT_MODEL, 'sensor_only', ()),
    ('sensor model alone, window fixed in time (denkf-pe-te-timed)', 'denkf-pe-te-timed',
     'sensor_only', ()),
    ('sensor model alone (PE+TE modules)', 'denkf-pe-te', 'sensor_only', ()),
    ('transition alone, open loop (PE+TE modules)', 'denkf-pe-te', 'open_loop', ()),
)


def trained_end_to_end(label):
    """Whether an ESTIMATORS row runs a model trained end to end through its own filter."""
    return 'trained end to end' in label


# The same filter with another contact score, for the contact table only: (label, model, params).
CONTACT_VARIANTS = (
    ('DEnKF-PE+TE, score from the innovation', 'denkf-pe-te',
     ('-p', 'virtual_force.contact_reference:=innovation')),
)


def read_topics(path: Path, topics):
    """{topic: [(header stamp ns, msg)]} of a bag, decoded by the official MCAP reader."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {t: [] for t in topics}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=list(topics)):
            st = msg.header.stamp
            out[channel.topic].append((st.sec * 1_000_000_000 + st.nanosec, msg))
    return out


def bag_truth(bag: Path):
    """(tip RMS spread in mm, push intervals [(start_ns, end_ns)]) of a simulated bag."""
    t = read_topics(bag, ['/sim/tip_pose_true', '/sim/push_wrench'])
    p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                  for _, m in t['/sim/tip_pose_true']])
    spread_mm = float(np.sqrt(((p - p.mean(axis=0)) ** 2).sum(axis=1).mean()) * 1000.0)
    pushes, start, last = [], None, None
    for stamp, m in t['/sim/push_wrench']:
        f = m.wrench.force
        on = (f.x * f.x + f.y * f.y + f.z * f.z) > 0.0
        if on and start is None:
            start = stamp
        if not on and start is not None:
            pushes.append((start, stamp))
            start = None
        last = stamp
    if start is not None:
        pushes.append((start, last))
    return spread_mm, pushes


def roc_auc(positive, negative):
    """P(score of a positive > score of a negative), ties counted half (Mann-Whitney)."""
    pos, neg = np.asarray(positive, float), np.asarray(negative, float)
    if len(pos) == 0 or len(neg) == 0:
        return None
    allv = np.concatenate([pos, neg])
    order = allv.argsort(kind='mergesort')
    ranks = np.empty(len(allv))
    sorted_v = allv[order]
    i = 0
    while i < len(allv):
        j = i
        while j + 1 < len(allv) and sorted_v[j + 1] == sorted_v[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def smoothed(values, rate_hz, tau_s):
    """Exponential window of time constant tau (the contact score's smoothing)."""
    a = 1.0 - math.exp(-1.0 / (rate_hz * tau_s))
    out, m = np.empty(len(values)), None
    for k, v in enumerate(values):
        m = v if m is None else m + a * (v - m)
        out[k] = m
    return out


def push_labels(stamps, pushes):
    """(push steps, free-motion steps) of `stamps`: within a push, and neither within one nor
    within AFTER_PUSH_S after one."""
    active = np.zeros(len(stamps), bool)
    after = np.zeros(len(stamps), bool)
    for a, b in pushes:
        active |= (stamps >= a) & (stamps < b)
        after |= (stamps >= b) & (stamps < b + int(AFTER_PUSH_S * 1e9))
    return active, ~active & ~after


def contact_figures(estimates: Path, pushes, rate_hz):
    forces = read_topics(estimates, ['/denkf/virtual_force'])['/denkf/virtual_force']
    stamps = np.array([s for s, _ in forces], dtype=np.int64)
    score = np.array([m.contact_score for _, m in forces])
    delta = np.array([m.delta for _, m in forces])
    flag = np.array([m.contact for _, m in forces])
    correction = smoothed([1000.0 * math.sqrt(sum(r * r for r in m.residual[:3]))
                           for _, m in forces], rate_hz, 0.3)
    active, free = push_labels(stamps, pushes)
    flagged, delays = 0, []
    for a, b in pushes:
        hits = np.nonzero((stamps >= a) & (stamps < b) & flag)[0]
        if len(hits):
            flagged += 1
            delays.append((stamps[hits[0]] - a) * 1e-9)
    return {
        'steps': int(len(stamps)), 'push_steps': int(active.sum()), 'free_steps': int(free.sum()),
        'pushes': len(pushes), 'pushes_flagged': flagged,
        'auc_contact_score': roc_auc(score[active], score[free]),
        'auc_delta': roc_auc(delta[active], delta[free]),
        'auc_correction': roc_auc(correction[active], correction[free]),
        'false_alarm_share': float(flag[free].mean()) if free.any() else None,
        'detection_delay_s': delays,
        'threshold': float(forces[0][1].contact_threshold) if forces else None,
    }


def replay(exe: Path, bag: Path, model_dir: Path, estimator: str, tmp: Path, extra=(), tag=''):
    stem = f'{bag.stem}-{model_dir.name}-{estimator}{tag}'
    summary, est = tmp / f'{stem}.json', tmp / f'{stem}.mcap'
    cmd = [str(exe), 'replay', str(bag), '--from-bag', '--params-file',
           str(ROOT / 'launch_configs' / 'arm_default.yaml'), '--seed', str(SEED),
           '--summary-json', str(summary)]
    if estimator == 'denkf':
        cmd += ['--out', str(est)]
    cmd += ['--', '--ros-args', '-p', f'filter.model_dir:={model_dir}', '-p', f'filter.estimator:={estimator}',
            *extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f'{" ".join(cmd)} failed:\n{r.stderr[-2000:]}')
    return json.loads(summary.read_text()), (est if estimator == 'denkf' else None)


def test_bags(test_dir: Path):
    bags = []
    for name, z in protocol.HELD_OUT_PLACEMENTS.items():
        for rate in protocol.TEST_RATES_HZ:
            bag = test_dir / f'{name}_{rate}hz.mcap'
            if not bag.is_file():
                raise SystemExit(f'{bag}: missing (python -m models.training prepare)')
            bags.append((bag, name, rate))
    return bags


def pooled(rows):
    n = sum(r['matched'] for r in rows)
    if not n:
        return None
    mean = lambda k: sum(r[k] * r['matched'] for r in rows) / n  # noqa: E731
    return {'bags': len(rows), 'matched': n, 'pos_mae_mm': mean('pos_mae_mm'),
            'pos_pct_spread': mean('pos_pct_spread'), 'rot_mae_rad': mean('rot_mae_rad')}


CONDITIONS = (
    ('20-50 Hz', lambda r: r['rate_hz'] >= 20),
    ('5-10 Hz', lambda r: r['rate_hz'] <= 10),
    ('unseen rates (7, 20, 40 Hz)', lambda r: r['rate_hz'] in protocol.UNSEEN_RATES_HZ),
    ('30 Hz', lambda r: r['rate_hz'] == 30),
    ('all', lambda r: True),
)


def relabelled(runs):
    """The previous report's runs under the label their model and mode have in ESTIMATORS now,
    where a row was renamed (an old default's label loses its "the default"); a run whose model
    and mode more than one row shares (the DPF at two particle counts) keeps its label."""
    labels = {label for label, _, _, _ in ESTIMATORS}
    by_model = {}
    for label, model, mode, _ in ESTIMATORS:
        by_model.setdefault((model, mode), []).append(label)
    for r in runs:
        now = by_model.get((r.get('model'), r.get('mode')), [])
        if r['estimator'] not in labels and len(now) == 1:
            r['estimator'] = now[0]
    return runs


def previous_rows(out: Path, only):
    """The rows of the previous report (`out` .json) that `only` does not name, to keep:
    (runs, contact variant rows). `only` None: none kept (every row replayed)."""
    if only is None:
        return [], []
    unknown = set(only) - {label for label, _, _, _ in ESTIMATORS} - {
        label for label, _, _ in CONTACT_VARIANTS}
    if unknown:
        raise SystemExit(f'--only: no rows {sorted(unknown)} (see ESTIMATORS in evaluate.py)')
    path = out.with_suffix('.json')
    if not path.is_file():
        raise SystemExit(f'--only keeps the other rows of {path}: there is none (evaluate once)')
    report = json.loads(path.read_text())
    kept = [r for r in relabelled(report['runs']) if r['estimator'] not in only]
    missing = {label for label, _, _, _ in ESTIMATORS if label not in only} - {
        r['estimator'] for r in kept}
    if missing:
        raise SystemExit(f'{path} has no rows {sorted(missing)}: name them in --only')
    return kept, [r for r in report.get('contact_variants', []) if r['estimator'] not in only]


def evaluate(test_dir: Path, models_dir: Path, out: Path, exe: Path, jobs: int, keep: Path,
             only=None):
    """Replays every row of ESTIMATORS on every test bag, or with `only` (labels) those rows,
    keeping the others from the previous report."""
    bags = test_bags(test_dir)
    kept, kept_variants = previous_rows(out, only)
    rows = [r for r in ESTIMATORS if only is None or r[0] in only]
    variant_rows = [r for r in CONTACT_VARIANTS if only is None or r[0] in only]
    for _, model, _, _ in rows:
        if not rate_bands.is_model(models_dir / model):
            raise SystemExit(f'{models_dir / model}: no model (python -m models.training all)')
    keep.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(jobs) as pool:
        truths = dict(zip([b for b, _, _ in bags],
                          pool.map(lambda b: bag_truth(b[0]), bags)))
        work = [(label, model, est, bag, name, rate) for label, model, est, _ in rows
                for bag, name, rate in bags]
        extras = {label: (extra, f'-{k}') for k, (label, _, _, extra) in enumerate(ESTIMATORS)}
        futures = [pool.submit(replay, exe, bag, models_dir / model, est, keep, *extras[label])
                   for label, model, est, bag, _, _ in work]
        variants = [(label, model, extra, bag, rate) for label, model, extra in variant_rows
                    for bag, _, rate in bags]
        variant_futures = [pool.submit(replay, exe, bag, models_dir / model, 'denkf', keep,
                                       extra, f'-variant{k}')
                           for k, (_, model, extra, bag, _) in enumerate(variants)]
        results = list(kept)
        for (label, model, est, bag, name, rate), f in tqdm(zip(work, futures), total=len(work),
                                                             desc='replays', unit='bag'):
            s, est_bag = f.result()
            spread, pushes = truths[bag]
            row = {'estimator': label, 'model': model, 'mode': est, 'bag': bag.name,
                   'placement': name, 'labels': list(protocol.HELD_OUT_PLACEMENTS[name]),
                   'rate_hz': rate, 'spread_mm': spread,
                   'pos_pct_spread': 100.0 * s['pos_mae_mm'] / spread,
                   **{k: s[k] for k in ('matched', 'pos_mae_mm', 'pos_rmse_mm', 'rot_mae_rad',
                                        'steps', 'filter_errors', 'ensemble_dropped')}}
            if est_bag is not None:
                row['contact'] = contact_figures(est_bag, pushes, rate)
                est_bag.unlink()
            results.append(row)
        contact_rows = list(kept_variants)
        for (label, _, _, bag, rate), f in tqdm(zip(variants, variant_futures),
                                                total=len(variants), desc='contact variants',
                                                unit='bag'):
            _, est_bag = f.result()
            contact_rows.append({'estimator': label, 'bag': bag.name, 'rate_hz': rate,
                                 'contact': contact_figures(est_bag, truths[bag][1], rate)})
            est_bag.unlink()
    results.sort(key=report_order(bags))
    contact_rows.sort(key=report_order(bags, CONTACT_VARIANTS))
    table = {label: {name: pooled([r for r in results if r['estimator'] == label and keep_(r)])
                     for name, keep_ in CONDITIONS} for label, _, _, _ in ESTIMATORS}
    report = {'protocol': {
        'held_out_placements': {k: list(v) for k, v in protocol.HELD_OUT_PLACEMENTS.items()},
        'test_rates_hz': list(protocol.TEST_RATES_HZ),
        'unseen_rates_hz': list(protocol.UNSEEN_RATES_HZ),
        'train_rates_hz': list(protocol.TRAIN_RATES_HZ),
        'test_seeds': [protocol.TEST_SEED_BASE, protocol.TEST_SEED_BASE + len(bags) - 1],
        'train_bags': training_bags(test_dir.parent / 'train', models_dir,
                                    test_dir.parent.parent / 'arrays' / 'train'),
        'ensemble': 32, 'replay_seed': SEED}, 'table': table, 'runs': results,
        'contact_variants': contact_rows}
    out.with_suffix('.json').write_text(json.dumps(report, indent=1) + '\n')
    out.write_text(render(report, test_dir))
    plot(report, out.with_name('evaluation.png'))
    print(out.read_text())
    return report


def report_order(bags, rows=ESTIMATORS):
    """The sort key of a report's runs: by row of `rows`, then by test bag, whichever rows were
    replayed this time (`--only`) and which kept."""
    row = {r[0]: k for k, r in enumerate(rows)}
    bag = {b.name: k for k, (b, _, _) in enumerate(bags)}
    return lambda run: (row[run['estimator']], bag[run['bag']])


def training_bags(train_dir: Path, models: Path, runs_dir: Path):
    """{'M': free-motion runs, 'P': push runs, 'Q': more push runs} of the training data: the
    bags in `train_dir` with the merged runs in `runs_dir` (a bag may be deleted once merged),
    or where neither is there (shipped models evaluated on a machine without their training
    data), the most that the evaluated models' manifests say they trained on."""
    names = ({b.stem for b in train_dir.glob('*.mcap')}
             | {d.parent.name for d in runs_dir.glob('*/meta.json')})
    on_disk = {kind: sum(1 for n in names if n.startswith(kind)) for kind in ('M', 'P', 'Q')}
    if any(on_disk.values()):
        return on_disk
    counts = {'M': 0, 'P': 0, 'Q': 0}
    model_dirs = {d for _, name, _, _ in ESTIMATORS for d in rate_bands.model_dirs(models / name)}
    for model_dir in model_dirs:
        metrics = json.loads((model_dir / 'manifest.json').read_text())['training'].get(
            'metrics', {})
        for kind in ('P', 'Q'):
            runs = [r for r in metrics.get('runs', []) if r.startswith(kind)]
            counts[kind] = max(counts[kind], 1 + max(map(protocol.run_number, runs), default=-1))
        counts['M'] = max(counts['M'], int(metrics.get('free_motion_runs', 0)))
    return counts


def seeds(base, count):
    return f'{base}-{base + count - 1}' if count else f'{base}.. (none here)'


def contact_summary(rows):
    c = [r['contact'] for r in rows if 'contact' in r]
    pushes = sum(x['pushes'] for x in c)
    flagged = sum(x['pushes_flagged'] for x in c)
    free = sum(x['free_steps'] for x in c)
    fa = sum(x['false_alarm_share'] * x['free_steps'] for x in c if x['free_steps'])
    delays = [d for x in c for d in x['detection_delay_s']]
    aucs = lambda k: [x[k] for x in c if x[k] is not None]  # noqa: E731
    return {
        'bags': len(c), 'pushes': pushes, 'flagged': flagged,
        'flagged_share': flagged / pushes if pushes else None,
        'false_alarm_share': fa / free if free else None,
        'auc_min': {k: min(aucs(k)) for k in ('auc_contact_score', 'auc_delta', 'auc_correction')
                    if aucs(k)},
        'auc_median': {k: float(np.median(aucs(k))) for k in
                       ('auc_contact_score', 'auc_delta', 'auc_correction') if aucs(k)},
        'delay_median_s': float(np.median(delays)) if delays else None,
        'delay_p90_s': float(np.percentile(delays, 90)) if delays else None,
    }


def render(report, test_dir):
    p = report['protocol']
    t = report['table']
    runs = report['runs']
    rel = test_dir.relative_to(ROOT) if test_dir.is_relative_to(ROOT) else test_dir
    lines = [
        '# Evaluation on held-out placements, rates and run seeds, measured by the node',
        '',
        'Regenerate: `.venv/bin/python -m models.training prepare` (data, once), then',
        '`.venv/bin/python -m models.training evaluate`. Every figure is `denkf replay BAG',
        f'--from-bag` (E = {p["ensemble"]}, seed {p["replay_seed"]}) pooled over bags weighted by '
        'their matched estimates, against the simulator\'s true tip pose.',
        '',
        f'Test bags (`{rel}`): every held-out placement at every test rate, 120 s each, with',
        f'random pushes, run seeds {p["test_seeds"][0]}-{p["test_seeds"][1]} (the training data holds '
        f'{seeds(protocol.TRAIN_SEED_BASE, p["train_bags"]["M"])} in free motion and '
        f'{seeds(protocol.TRAIN_PUSH_SEED_BASE, p["train_bags"]["P"])} with pushes'
        + (f' and {seeds(protocol.TRAIN_EXTRA_PUSH_SEED_BASE, p["train_bags"]["Q"])} more'
           if p['train_bags'].get('Q') else '') + ', of which a '
        'model\'s manifest, `training.data` and `training.metrics.training_windows`, says how much '
        'it trained on; contact '
        f'calibration {protocol.CALIBRATION_SEED_BASE}-{protocol.CALIBRATION_SEED_BASE + 7} and '
        f'{protocol.RATE_CALIBRATION_SEED_BASE}-'
        f'{protocol.RATE_CALIBRATION_SEED_BASE + protocol.RATE_CALIBRATION_BAGS * len(protocol.TRAIN_RATES_HZ) - 1}), '
        'the default simulated robot.',
        'Held-out placements (never drawn in training): ' + ', '.join(
            f'{k} = {v}' for k, v in p['held_out_placements'].items()) + '.',
        f'Test rates: {p["test_rates_hz"]} Hz; never trained: {p["unseen_rates_hz"]} Hz '
        f'(training rates {p["train_rates_hz"]} Hz).',
        'Error as a share of the arm\'s motion: position MAE / the tip\'s RMS spread about its '
        'mean position in that bag.',
        '',
        'Position MAE mm (% of the tip\'s RMS spread) / orientation MAE rad:',
        '',
        '| estimator | ' + ' | '.join(name for name, _ in CONDITIONS) + ' |',
        '|---|' + '---|' * len(CONDITIONS),
    ]
    for label, row in t.items():
        cells = [f'{c["pos_mae_mm"]:.1f} ({c["pos_pct_spread"]:.2f}%) / {c["rot_mae_rad"]:.3f}'
                 if c else 'n/a' for c in row.values()]
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    best = ESTIMATORS[0][0]
    lines += ['', ordering(t)]
    lines += ['', f'{best} by bag (position MAE mm, % of spread; rows: placement, columns: rate):',
              '', '| placement | ' + ' | '.join(f'{r} Hz' for r in p['test_rates_hz']) + ' |',
              '|---|' + '---|' * len(p['test_rates_hz'])]
    for name, z in p['held_out_placements'].items():
        cells = []
        for rate in p['test_rates_hz']:
            r = [x for x in runs if x['estimator'] == best and x['placement'] == name
                 and x['rate_hz'] == rate]
            cells.append(f'{r[0]["pos_mae_mm"]:.1f} ({r[0]["pos_pct_spread"]:.1f}%)' if r else '')
        lines.append(f'| {name} {z} | ' + ' | '.join(cells) + ' |')
    lines += ['', 'Contact (pushes of the simulator, ground truth /sim/push_wrench; free motion: no '
              f'push and not within {AFTER_PUSH_S} s after one):', '',
              '| model | pushes flagged while they act | free-motion steps flagged | '
              'ROC AUC contact_score, min / median over bags | delta (paper) | smoothed '
              'correction norm | detection delay median / p90 |',
              '|---|---|---|---|---|---|---|']
    contact_labels = [label for label, _, est, _ in ESTIMATORS if est == 'denkf'] + [
        label for label, _, _ in CONTACT_VARIANTS]
    every = runs + report.get('contact_variants', [])
    for label in contact_labels:
        c = contact_summary([r for r in every if r['estimator'] == label])
        auc = lambda k: (f'{c["auc_min"][k]:.3f} / {c["auc_median"][k]:.3f}'  # noqa: E731
                         if k in c['auc_min'] else 'n/a')
        fs = f'{100 * c["flagged_share"]:.1f}%' if c['flagged_share'] is not None else 'n/a'
        fa = f'{100 * c["false_alarm_share"]:.2f}%' if c['false_alarm_share'] is not None else 'n/a'
        dl = (f'{c["delay_median_s"]:.2f} / {c["delay_p90_s"]:.2f} s'
              if c['delay_median_s'] is not None else 'n/a')
        lines.append(f'| {label} | {c["flagged"]} of {c["pushes"]} ({fs}) | {fa} | '
                     f'{auc("auc_contact_score")} | {auc("auc_delta")} | {auc("auc_correction")} '
                     f'| {dl} |')
    if CONTACT_VARIANTS:
        lines += ['', 'A variant keeps its model\'s calibrated threshold and window (set for the '
                  'model\'s own score): of its row only the ROC AUC compares.']
    default = ESTIMATORS[0][0]
    lines += ['', f'Contact per test rate, {default} (its threshold at each rate as the node '
              'takes it: `threshold`, from the manifest\'s per-rate thresholds where it has them):',
              '', '| rate | threshold | pushes flagged while they act | free-motion steps flagged '
              '| ROC AUC contact_score, min / median |', '|---|---|---|---|---|']
    for rate in p['test_rates_hz']:
        at = [r for r in runs if r['estimator'] == default and r['rate_hz'] == rate]
        c = contact_summary(at)
        if not c['bags']:
            continue
        thresholds = sorted({r['contact']['threshold'] for r in at if 'contact' in r})
        fa = f'{100 * c["false_alarm_share"]:.2f}%' if c['false_alarm_share'] is not None else 'n/a'
        auc = c['auc_min'].get('auc_contact_score'), c['auc_median'].get('auc_contact_score')
        lines.append(f'| {rate} Hz | {", ".join(f"{t:.3f}" for t in thresholds)} | '
                     f'{c["flagged"]} of {c["pushes"]} | {fa} | '
                     + (f'{auc[0]:.3f} / {auc[1]:.3f}' if auc[0] is not None else 'n/a') + ' |')
    return '\n'.join(lines) + '\n'


# The modules the baselines run on and are trained end to end from.
MODULES_MODEL = 'denkf-pe-te'


def ordering(table):
    """The paper's comparison (the paper: DEnKF 25.78 mm, dEKF 41.96, DPF 34.32, fixed Z): the
    DEnKF's position MAE over all test bags against each baseline filter's, like with like:
    on the same modules (MODULES_MODEL's), and trained end to end through each filter from
    those modules (the other models)."""
    own = MODULES_MODEL
    sentences = []
    for group, member in (
            ('on the DEnKF\'s modules', lambda label, model: model == own),
            ('trained end to end', lambda label, model: trained_end_to_end(label))):
        rows = [(label, est) for label, model, est, _ in ESTIMATORS
                if member(label, model) and est in ('denkf', 'dekf', 'dpf')
                and table[label]['all']]
        ours = next((label for label, est in rows if est == 'denkf'), None)
        if ours is None:
            continue
        mine = table[ours]['all']['pos_mae_mm']
        parts = []
        for label, est in rows:
            if est == 'denkf':
                continue
            other = table[label]['all']['pos_mae_mm']
            gap = 100.0 * (1.0 - mine / other)
            parts.append(f'{abs(gap):.1f}% {"below" if gap >= 0 else "above"} {label} '
                         f'({other:.1f} mm)')
        if parts:
            sentences.append(f'{group}, {ours} ({mine:.1f} mm) is ' + ', '.join(parts))
    if not sentences:
        return ''
    return ('The paper\'s ordering (DEnKF best, at least 24% below the dEKF), position MAE over '
            'all test bags: ' + '; '.join(sentences) + '. Rows "(PE+TE modules)" run the '
            'DEnKF\'s own modules; rows "trained end to end" start from the same modules and '
            'train 1000 steps through their own filter, the DEnKF\'s row of that kind as well '
            '(configs in `models/training/configs`). Each estimator runs with its own inflation '
            'calibrated on the calibration bags (manifest `filter`).')


def plot(report, out: Path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    p = report['protocol']
    rates = p['test_rates_hz']
    fig, axes = plt.subplots(1, 2, figsize=(12, 8))
    # One colour per row (tab20 then tab20b: more rows than one map holds); the sensor alone
    # and the open loop by their marker, the models trained end to end through their filter
    # dashed.
    colours = plt.get_cmap('tab20').colors + plt.get_cmap('tab20b').colors
    markers = {'sensor_only': 's', 'open_loop': 'x'}
    for k, (label, _, mode, _) in enumerate(ESTIMATORS):
        rows = [r for r in report['runs'] if r['estimator'] == label]
        ys = [pooled([r for r in rows if r['rate_hz'] == hz]) for hz in rates]
        style = dict(color=colours[k % len(colours)], marker=markers.get(mode, 'o'), label=label,
                     ls='--' if trained_end_to_end(label) else '-')
        axes[0].plot(rates, [y['pos_pct_spread'] if y else np.nan for y in ys], **style)
        axes[1].plot(rates, [y['rot_mae_rad'] if y else np.nan for y in ys], **style)
    for ax, title in zip(axes, ('position MAE, % of the tip\'s RMS spread', 'orientation MAE, rad')):
        ax.set_xlabel('rate, Hz (unseen: ' + ', '.join(map(str, p['unseen_rates_hz'])) + ')')
        ax.set_title(title)
        ax.set_yscale('log')
        ax.grid(alpha=0.3, which='both')
    axes[0].axhline(1.0, color='k', lw=0.8, ls=':')
    handles, labels = axes[0].get_legend_handles_labels()
    # Two columns below the axes: the labels are long (the whole legend in the saved figure).
    fig.legend(handles, labels, loc='lower center', ncol=2, fontsize=7, frameon=False)
    fig.suptitle('Held-out placements and seeds, measured by denkf replay')
    # Room below the axes for the legend's rows (two columns), above it for the title.
    legend_rows = (len(labels) + 1) // 2
    fig.tight_layout(rect=(0, 0.03 + 0.017 * legend_rows, 1, 0.96))
    fig.savefig(out, dpi=110, bbox_inches='tight')
    plt.close(fig)
