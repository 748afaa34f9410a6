"""The paper's ablation, measured by the Rust node in replay (`denkf replay`), not by torch.

Held-out simulated bags of the default robot (run seeds outside the training ones) go through
`denkf replay BAG --from-bag` with each shipped model, and with the two single-model
baselines on the DEnKF-PE+TE modules (`estimator: sensor_only`, `estimator: open_loop`).
Conditions, as in the paper:
  fixed Z             D1 at 30 Hz (the placement and rate DEnKF-Fix was trained on)
  multiple Z          D1..D10 at 30 Hz
  multiple Z and f_s  D1..D10 at 5, 10, 30 and 50 Hz
Each cell pools the per-bag errors weighted by their matched estimates: EE position MAE (mm) and
orientation error (rad, the angle between the estimated and true orientations).
"""
import json
import re
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[2]
BAG_NAME = re.compile(r'D(\d+)_(\d+)hz\.mcap$')
ESTIMATORS = (
    ('DEnKF-Fix', 'denkf-fix', 'denkf'),
    ('DEnKF-PE', 'denkf-pe', 'denkf'),
    ('DEnKF-PE+TE', 'denkf-pe-te', 'denkf'),
    ('sensor model alone (PE+TE modules)', 'denkf-pe-te', 'sensor_only'),
    ('transition model alone, open loop (PE+TE modules)', 'denkf-pe-te', 'open_loop'),
)
CONDITIONS = (
    ('fixed Z', lambda d, hz: d == 1 and hz == 30),
    ('multiple Z', lambda d, hz: hz == 30),
    ('multiple Z and f_s', lambda d, hz: True),
)
SEED = 0


def replay(exe: Path, bag: Path, model_dir: Path, estimator: str, tmp: Path):
    out = tmp / f'{bag.stem}-{model_dir.name}-{estimator}.json'
    cmd = [str(exe), 'replay', str(bag), '--from-bag', '--params-file',
           str(ROOT / 'launch_configs' / 'arm_default.yaml'), '--seed', str(SEED),
           '--summary-json', str(out), '--', '--ros-args', '-p', f'model_dir:={model_dir}',
           '-p', f'estimator:={estimator}']
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f'{" ".join(cmd)} failed:\n{r.stderr[-2000:]}')
    return json.loads(out.read_text())


def pooled(rows):
    n = sum(r['matched'] for r in rows)
    if n == 0:
        return None
    def mean(key):
        return sum(r[key] * r['matched'] for r in rows) / n
    return {'bags': len(rows), 'matched': n, 'pos_mae_mm': mean('pos_mae_mm'),
            'rot_mae_rad': mean('rot_mae_rad'), 'pos_rmse_mm': (sum(
                r['pos_rmse_mm'] ** 2 * r['matched'] for r in rows) / n) ** 0.5}


def ablation(test_dir: Path, models_dir: Path, out: Path, exe: Path, jobs: int):
    bags = []
    for bag in sorted(test_dir.glob('D*_*hz.mcap')):
        m = BAG_NAME.search(bag.name)
        if m:
            bags.append((bag, int(m.group(1)), int(m.group(2))))
    if not bags:
        raise SystemExit(f'no held-out bags D*_*hz.mcap in {test_dir} '
                         '(python -m models.training prepare)')
    for _, model, _ in ESTIMATORS:
        if not (models_dir / model / 'manifest.json').is_file():
            raise SystemExit(f'{models_dir / model}: no model (python -m models.training all)')
    jobs_list = [(label, model, est, bag, d, hz) for label, model, est in ESTIMATORS
                 for bag, d, hz in bags]
    results = []
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(jobs) as pool:
        futures = [pool.submit(replay, exe, bag, models_dir / model, est, Path(tmp))
                   for label, model, est, bag, d, hz in jobs_list]
        for (label, model, est, bag, d, hz), f in tqdm(zip(jobs_list, futures),
                                                        total=len(futures), desc='replays'):
            s = f.result()
            results.append({'estimator': label, 'model': model, 'mode': est, 'bag': bag.name,
                             'placement': d, 'rate_hz': hz, **{k: s[k] for k in (
                                 'matched', 'pos_mae_mm', 'pos_rmse_mm', 'rot_mae_rad',
                                 'steps', 'steps_per_s', 'filter_errors')}})
    table = {label: {name: pooled([r for r in results if r['estimator'] == label
                                   and keep(r['placement'], r['rate_hz'])])
                     for name, keep in CONDITIONS} for label, _, _ in ESTIMATORS}
    per_rate = {label: {hz: pooled([r for r in results if r['estimator'] == label
                                    and r['rate_hz'] == hz]) for hz in (5, 10, 30, 50)}
                for label, _, _ in ESTIMATORS}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix('.json').write_text(json.dumps(
        {'table': table, 'per_rate': per_rate, 'runs': results}, indent=1) + '\n')
    out.write_text(render(table, per_rate, bags, test_dir))
    print(out.read_text())


def render(table, per_rate, bags, test_dir):
    lines = [
        '# Ablation on held-out simulated bags, measured by the node in replay',
        '',
        'Regenerate: `.venv/bin/python -m models.training prepare` (data, once), then',
        '`.venv/bin/python -m models.training ablation`. Each figure is `denkf replay BAG --from-bag`',
        f'(seed {SEED}, E = 32) pooled over the bags of the condition: EE position MAE (mm) / '
        'orientation error (rad).',
        f'{len(bags)} held-out bags in `{test_dir.relative_to(ROOT) if test_dir.is_relative_to(ROOT) else test_dir}` '
        '(`denkf datasets --duration 120 --seed-base 5000`: run seeds 5000-5039, the training bags '
        'use 1000-1039), the default simulated robot.',
        '',
        '| estimator | fixed Z | multiple Z | multiple Z and f_s |',
        '|---|---|---|---|',
    ]
    for label, row in table.items():
        cells = [f'{c["pos_mae_mm"]:.1f} / {c["rot_mae_rad"]:.3f}' if c else 'n/a'
                 for c in row.values()]
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    lines += ['', 'By rate over the ten placements (position MAE, mm):', '',
              '| estimator | 5 Hz | 10 Hz | 30 Hz | 50 Hz |', '|---|---|---|---|---|']
    for label, row in per_rate.items():
        cells = [f'{c["pos_mae_mm"]:.1f}' if c else 'n/a' for c in row.values()]
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'
