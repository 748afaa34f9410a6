"""Where the contact score loses its separation: per bag, the ROC AUC (push steps against
free-motion steps, as `evaluate` counts them) of
  deflection    |tip with pushes - tip of the same run without them| (the same seed simulated
                again without `--pushes`): what a detector that knew the arm's free motion
                exactly could reach;
  truth - g     |true tip - g(commands)| in units of the free-motion model's std (per step when
                the model gives one, and with its constant `residual_std`): what the score could
                reach with a perfect estimate of the tip;
  node          the node's `contact_score` (`denkf replay --from-bag`, the model's calibration).

    .venv/bin/python models/tools/contact_ceiling.py --model models/denkf-pe-te \
        out/data/calibration/C0[0-7]_*.mcap --seed-base 3000

A bag's run seed is `--seed-base` plus its index (`C03_...` -> 3003: the protocol's naming).
The model's free-motion graph runs here through ONNX Runtime on the commands at its lags, read
from the bag's pressure topic at the step times as the node reads them (`round(lag * f_s)`
commands back).
"""
import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from models.training.calibrate import scores  # noqa: E402
from models.training import rate_bands  # noqa: E402
from models.training.evaluate import bag_truth, push_labels, read_topics, replay, roc_auc  # noqa: E402

EXE = ROOT / 'target' / 'release' / 'denkf'


def positions(bag: Path, topic='/sim/tip_pose_true'):
    msgs = read_topics(bag, [topic])[topic]
    stamps = np.array([s for s, _ in msgs], dtype=np.int64)
    p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in msgs])
    return stamps, p


def free_motion(model: Path, bag: Path, rate_hz: float):
    """(stamps, g [N,3] m, sigma [N,3] m or None, residual_std [3] m) at the command stamps;
    `model` a model directory or a rate-band set (its band's at `rate_hz`, as the node)."""
    model = rate_bands.model_dir_at(model, rate_hz)
    manifest = json.loads((model / 'manifest.json').read_text())
    fm = manifest['free_motion']
    norm = manifest['normalisation']
    a_mean, a_std = np.array(norm['action']['mean']), np.array(norm['action']['std'])
    s_mean, s_std = np.array(norm['state']['mean'][:3]), np.array(norm['state']['std'][:3])
    msgs = read_topics(bag, ['/arm/pressure/command'])['/arm/pressure/command']
    stamps = np.array([s for s, _ in msgs], dtype=np.int64)
    # The node's unit is the model's (kPa here); the bag's commands are in Pa.
    scale = 1e-3 if manifest.get('units', {}).get('action', ['Pa'])[0] == 'kPa' else 1.0
    a = (np.array([list(m.pressures) for _, m in msgs]) * scale - a_mean) / a_std
    back = np.round(np.array(fm['lags_s']) * rate_hz).astype(int)
    idx = np.maximum(np.arange(len(a))[:, None] - back[None, :], 0)
    commands = a[idx].reshape(len(a), -1).astype(np.float32)
    session = ort.InferenceSession(str(model / fm['module']['file']),
                                   providers=['CPUExecutionProvider'])
    names = [o.name for o in session.get_outputs()]
    out = dict(zip(names, session.run(names, {'commands': commands})))
    g = out['position'] * s_std + s_mean
    sigma = out['position_std'] * s_std if 'position_std' in out else None
    return stamps, g, sigma, np.array(fm['residual_std']) * s_std


def nearest(src_stamps, values, at):
    i = np.clip(np.searchsorted(src_stamps, at), 0, len(src_stamps) - 1)
    return values[i]


def analyse(bag: Path, model: Path, seed: int, tmp: Path):
    rate = float(re.search(r'_(\d+)hz', bag.name).group(1))
    from mcap.reader import make_reader
    with open(bag, 'rb') as f:
        channels = make_reader(f).get_summary().channels.values()
    mounts = sorted(int(c.topic.rsplit('_', 1)[1]) for c in channels
                    if c.topic.startswith('/arm/imu/mount_'))
    twin = tmp / f'{bag.stem}-no-pushes.mcap'
    subprocess.run([str(EXE), 'sim', '--out', str(twin), '--rate', f'{rate:g}', '--seed',
                    str(seed), '--duration', '120', '--imu-locations',
                    ','.join(map(str, mounts))], check=True, capture_output=True)
    _, pushes = bag_truth(bag)
    t, tip = positions(bag)
    t_free, tip_free = positions(twin)
    if len(t) != len(t_free) or not np.allclose(tip[:5], tip_free[:5], atol=1e-9):
        raise SystemExit(f'{bag}: the run without pushes does not start as the bag '
                         f'(seed {seed}?)')
    deflection = np.linalg.norm(tip - tip_free, axis=1)
    active, free = push_labels(t, pushes)
    row = {'bag': bag.name, 'pushes': len(pushes),
           'deflection_mm_median_in_pushes': float(np.median(deflection[active]) * 1000),
           'auc_deflection': roc_auc(deflection[active], deflection[free])}
    gt, g, sigma, residual = free_motion(model, bag, rate)
    tip_at = nearest(t, tip, gt)
    a2, f2 = push_labels(gt, pushes)
    gap = tip_at - g
    row['g_error_mm_free'] = float(np.linalg.norm(gap[f2], axis=1).mean() * 1000)
    row['auc_truth_minus_g_constant_std'] = roc_auc(
        np.linalg.norm(gap / residual, axis=1)[a2], np.linalg.norm(gap / residual, axis=1)[f2])
    if sigma is not None:
        z = np.linalg.norm(gap / sigma, axis=1)
        row['auc_truth_minus_g_per_step_std'] = roc_auc(z[a2], z[f2])
    _, est = replay(EXE, bag, model, 'denkf', tmp)
    row['auc_node'] = roc_auc(*scores(est, pushes))
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bags', nargs='+', type=Path)
    ap.add_argument('--model', type=Path, default=ROOT / 'models' / 'denkf-pe-te')
    ap.add_argument('--seed-base', type=int, required=True)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for bag in args.bags:
            index = int(re.match(r'[A-Z]+(\d+)_', bag.name).group(1))
            rows.append(analyse(bag, args.model, args.seed_base + index, Path(tmp)))
            print(json.dumps(rows[-1]), flush=True)
    keys = [k for k in rows[0] if k.startswith('auc_')]
    print('median AUC: ' + ', '.join(
        f'{k[4:]} {np.median([r[k] for r in rows if r.get(k) is not None]):.3f}' for k in keys))


if __name__ == '__main__':
    main()
