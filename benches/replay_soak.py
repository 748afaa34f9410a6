#!/usr/bin/env python3
"""Soak of `denkf replay`: one simulated hour through the whole estimator as fast as it goes,
with its resident memory sampled as it runs.

    .venv/bin/python benches/replay_soak.py [--seconds 3600] [--rate 30] [--params-file F]

Makes the bag once (`denkf sim`, pushes on, run seed 9050) under out/soak/, replays it with the
shipped model, and prints: steps, steps/s, step latency (p50, p99, max), and the resident set
size (VmRSS) after the first tenth of the run, at its largest, and its growth from the first
tenth to the end. Sampling every 50 ms from /proc.
"""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rss_kib(pid):
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except FileNotFoundError:
        return None
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--seconds', type=int, default=3600)
    ap.add_argument('--rate', type=int, default=30)
    ap.add_argument('--params-file', default='launch_configs/arm_default.yaml')
    args = ap.parse_args()
    subprocess.run(['cargo', 'build', '--release', '--quiet'], cwd=ROOT, check=True)
    exe = ROOT / 'target' / 'release' / 'denkf'
    out = ROOT / 'out' / 'soak'
    out.mkdir(parents=True, exist_ok=True)
    bag = out / f'soak_{args.seconds}s_{args.rate}hz.mcap'
    if not bag.exists():
        subprocess.run([str(exe), 'sim', '--out', str(bag), '--duration', str(args.seconds),
                        '--rate', str(args.rate), '--imu-locations', '1,5,9,14,18', '--pushes',
                        '--seed', '9050'], check=True)
    summary = out / 'summary.json'
    t0 = time.monotonic()
    p = subprocess.Popen([str(exe), 'replay', str(bag), '--params-file', args.params_file,
                          '--summary-json', str(summary)], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    samples = []
    while p.poll() is None:
        r = rss_kib(p.pid)
        if r is not None:
            samples.append((time.monotonic() - t0, r))
        time.sleep(0.05)
    stdout = p.stdout.read()
    if p.returncode != 0:
        sys.exit(f'replay failed:\n{stdout}')
    s = json.loads(summary.read_text())
    wall = samples[-1][0]
    after_tenth = [r for t, r in samples if t >= 0.1 * wall]
    first, last, peak = after_tenth[0], samples[-1][1], max(r for _, r in samples)
    print(f'bag: {bag.relative_to(ROOT)} ({args.seconds} s simulated at {args.rate} Hz)')
    print(f'steps: {s["steps"]}  wall {s["wall_s"]:.1f} s  steps/s {s["steps_per_s"]:.0f}  '
          f'({s["steps"] / max(s["wall_s"], 1e-9) / args.rate:.0f}x real time)')
    print(f'step latency: p50 {s["step_latency_p50_ms"]:.3f} ms  p99 {s["step_latency_p99_ms"]:.3f} ms  '
          f'max {s["step_latency_max_ms"]:.3f} ms, {s["steps_over_10_ms"]} steps over 10 ms')
    print(f'RSS: {first / 1024:.1f} MiB after the first tenth, peak {peak / 1024:.1f} MiB, '
          f'{last / 1024:.1f} MiB at the end: growth {(last - first) / 1024:+.2f} MiB '
          f'({len(samples)} samples)')
    print(f'accuracy: position MAE {s["pos_mae_mm"]:.1f} mm over {s["matched"]} estimates; '
          f'filter errors {s["filter_errors"]}')


if __name__ == '__main__':
    main()
