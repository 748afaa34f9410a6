#!/usr/bin/env python3
"""How much of the tip's motion one IMU period hides, per rate: the floor under the low-rate error.

    .venv/bin/python models/tools/rate_floor.py --seed 4242 --rates 5,7,10,20,30,50
    .venv/bin/python models/tools/rate_floor.py --seed 4242 --rates 5,10,30 --replay

The simulator's IMUs report the box average of their samples over each output period (as a
real IMU's decimation filter does), and the motion of a run depends on its seed alone, not on
the output rate. So one run simulated at 200 Hz gives the tip's path finely, and per rate it
shows what the tick's data can know at best:
  - `period mean`: the error of reporting the tip's mean position over the last period (what
    box-averaged data describe) as the tip at the tick;
  - `extrapolated`: the same, moved on by half a period at the velocity of the last two period
    means (a constant-velocity guess from perfect period means).
With --transition MODEL_DIR, the model's transition graph (ONNX Runtime, masks off) takes one
step from the true state at each tick (pose, and the mean velocity over the last period as the
shipped state has it) with the tick's pressure command, against the tip at the next tick; beside
it the constant-position and constant-velocity guesses from the same true state (rates that
divide 200 Hz only).
With --replay, the same seed is also simulated at each rate and replayed by the node
(`denkf replay --from-bag`, the shipped params) as the DEnKF and the sensor model alone, and
each estimate is compared with the tip at its tick, with the period mean, and with the tip
50-200 ms before the tick: the column that is smallest says what the estimate follows.
Bags go to a temporary directory; nothing is written in the repository.
"""
import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
FINE_HZ = 200


def poses(bag: Path, topic: str):
    """{stamp ns: position mm} of a PoseStamped or PoseWithCovarianceStamped topic."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {}
    with open(bag, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
            p = msg.pose.position if hasattr(msg.pose, 'position') else msg.pose.pose.position
            out[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = \
                np.array([p.x, p.y, p.z]) * 1000.0
    return out


def sim(exe: Path, out: Path, rate, seed, seconds):
    subprocess.run([str(exe), 'sim', '--out', str(out), '--rate', str(rate), '--seed', str(seed),
                    '--duration', str(seconds), '--imu-locations', '1,5,9,14,18', '--pushes'],
                   check=True, capture_output=True)


def one_step(args, tmp: Path, rates, stamps, fine):
    """The transition's one-step error from the true state, per rate (see the module doc)."""
    import json

    import onnxruntime as ort
    manifest = json.loads((args.transition / 'manifest.json').read_text())
    norm = manifest['normalisation']
    sm, ss = np.array(norm['state']['mean']), np.array(norm['state']['std'])
    am, as_ = np.array(norm['action']['mean']), np.array(norm['action']['std'])
    module = manifest['modules']['transition']
    session = ort.InferenceSession(str(args.transition / module['file']),
                                   providers=['CPUExecutionProvider'])
    pose = poses_with_orientation(tmp / 'fine.mcap')
    print('rate Hz | one-step position error mm: learned transition | constant position | '
          'constant velocity')
    for hz in rates:
        k = FINE_HZ / hz
        if abs(k - round(k)) > 1e-9:
            continue
        k = int(round(k))
        bag = tmp / f't{hz:g}.mcap'
        sim(args.exe, bag, hz, args.seed, args.seconds)
        out = tmp / f't{hz:g}'
        subprocess.run([str(args.exe), 'extract', str(bag), '--from-bag', '--truth-topic',
                        '/sim/tip_pose_true', '--out', str(out)], check=True,
                       capture_output=True, cwd=ROOT)
        arrays = out / bag.stem
        ticks = np.load(arrays / 'stamp_ns.npy')
        action, has_action = np.load(arrays / 'action.npy'), np.load(arrays / 'has_action.npy')
        index = {t: i for i, t in enumerate(stamps)}
        rows = []
        for j in range(len(ticks) - 1):
            i, i_next = index.get(int(ticks[j])), index.get(int(ticks[j + 1]))
            if not has_action[j] or i is None or i_next is None or i < k:
                continue
            p = pose[i].copy()
            if p[6] < 0:
                p[3:] *= -1
            v = (p[:3] - pose[i - k][:3]) * hz
            rows.append((np.concatenate([p, v]), action[j], pose[i_next][:3]))
        state = np.array([r[0] for r in rows])
        feed = {'state': ((state - sm) / ss).astype(np.float32),
                'action': ((np.array([r[1] for r in rows]) - am) / as_).astype(np.float32),
                'rate_hz': np.full((len(rows), 1), hz, np.float32)}
        for m in module['masks']:
            feed[m['name']] = np.ones((len(rows), m['size']), np.float32)
        predicted = session.run(None, feed)[0] * ss + sm
        truth = np.array([r[2] for r in rows])
        err = lambda guess: np.linalg.norm(guess - truth, axis=1).mean() * 1000.0
        print(f'{hz:7g} | {err(predicted[:, :3]):47.1f} | {err(state[:, :3]):17.1f} | '
              f'{err(state[:, :3] + state[:, 7:10] / hz):17.1f}')


def poses_with_orientation(bag: Path):
    """[N, 7] true tip poses (m, quaternion) in stamp order."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {}
    with open(bag, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=['/sim/tip_pose_true']):
            p, q = msg.pose.position, msg.pose.orientation
            out[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = \
                np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w])
    return np.array([out[t] for t in sorted(out)])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--exe', type=Path, default=ROOT / 'target' / 'release' / 'denkf')
    ap.add_argument('--seed', type=int, default=4242)
    ap.add_argument('--seconds', type=float, default=120.0)
    ap.add_argument('--rates', default='5,7,10,20,30,50')
    ap.add_argument('--transition', type=Path, metavar='MODEL_DIR',
                    help="one step of this model's transition from the true state, per rate")
    ap.add_argument('--replay', action='store_true',
                    help='also replay each rate through the node and say what the estimate follows')
    args = ap.parse_args()
    rates = [float(r) for r in args.rates.split(',')]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sim(args.exe, tmp / 'fine.mcap', FINE_HZ, args.seed, args.seconds)
        fine = poses(tmp / 'fine.mcap', '/sim/tip_pose_true')
        stamps = np.array(sorted(fine))
        x = np.array([fine[t] for t in stamps])
        spread = np.sqrt(((x - x.mean(0)) ** 2).sum(1).mean())
        speed = np.linalg.norm(np.gradient(x, 1.0 / FINE_HZ, axis=0), axis=1)
        print(f'seed {args.seed}, {args.seconds:g} s: tip RMS spread {spread:.1f} mm, '
              f'RMS speed {np.sqrt((speed ** 2).mean()):.0f} mm/s')
        print('rate Hz | period mean MAE mm | extrapolated MAE mm')
        for hz in rates:
            k = int(round(FINE_HZ / hz))
            ticks = np.arange(2 * k, len(x), k)
            now = np.array([x[i - k + 1:i + 1].mean(0) for i in ticks])
            before = np.array([x[i - 2 * k + 1:i - k + 1].mean(0) for i in ticks])
            mean_err = np.linalg.norm(x[ticks] - now, axis=1).mean()
            ext_err = np.linalg.norm(x[ticks] - (now + 0.5 * (now - before)), axis=1).mean()
            print(f'{hz:7g} | {mean_err:18.1f} | {ext_err:19.1f}')
        if args.transition:
            one_step(args, tmp, rates, stamps, fine)
        if not args.replay:
            return 0
        print('rate Hz | estimator | MAE vs the tip at the tick | vs the period mean | '
              'vs the tip 50 / 100 / 150 / 200 ms before')
        for hz in rates:
            bag = tmp / f'c{hz:g}.mcap'
            sim(args.exe, bag, hz, args.seed, args.seconds)
            for estimator in ('denkf', 'sensor_only'):
                est = tmp / f'e{hz:g}_{estimator}.mcap'
                subprocess.run([str(args.exe), 'replay', str(bag), '--from-bag', '--out', str(est),
                                '--', '--ros-args', '-p', f'filter.estimator:={estimator}'],
                               check=True, capture_output=True)
                rows = []
                period = 1e9 / hz
                for t, p in poses(est, '/denkf/pose').items():
                    i = np.searchsorted(stamps, t)
                    if i >= len(stamps) or stamps[i] != t:
                        continue
                    lo = np.searchsorted(stamps, t - period, side='right')
                    lagged = [np.linalg.norm(p - x[max(0, i - int(round(lag * FINE_HZ)))])
                              for lag in (0.05, 0.1, 0.15, 0.2)]
                    rows.append([np.linalg.norm(p - x[i]), np.linalg.norm(p - x[lo:i + 1].mean(0)),
                                 *lagged])
                r = np.mean(rows, axis=0)
                print(f'{hz:7g} | {estimator:<11} | {r[0]:26.1f} | {r[1]:18.1f} | '
                      + ' / '.join(f'{v:.1f}' for v in r[2:]))
    return 0


if __name__ == '__main__':
    sys.exit(main())
