#!/usr/bin/env python3
"""The window fixed in time, one case that the trainer and the node must both reproduce.

    .venv/bin/python models/tools/make_window_case.py           # (re)writes the case
    .venv/bin/python models/tools/make_window_case.py --check   # the trainer still gives it

A run of observations at irregular stamps (jitter, one IMU missing for a while, a gap longer than
the window's max_gap_s, a stamp on the window's grid) goes through the trainer's own path
(`data.Samples` with `spacing_s`, its `_observe`) with an identity normalisation; the windows it
builds after each observation are written to tests/data/timed_window_case.json, which
`src/onnx/window.rs`'s test feeds to the node's `ObservationWindow`.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

CASE = ROOT / 'tests' / 'data' / 'timed_window_case.json'
WINDOW, SPACING_S, MAX_GAP_S = 4, 0.05, 0.12
# Far from zero, as bag stamps are: the node must not lose the nanoseconds.
EPOCH_NS = 1_766_000_000_123_456_789


def case_inputs():
    rng = np.random.default_rng(7)
    stamps_ms = [0, 31, 60, 100, 150, 178, 205, 400, 433, 470, 500]   # 205 -> 400: a gap
    n = len(stamps_ms)
    stamp_ns = np.array([EPOCH_NS + ms * 1_000_000 for ms in stamps_ms], dtype=np.int64)
    obs = np.round(rng.normal(size=(n, 5, 6)), 3)
    present = np.ones((n, 5), dtype=np.float32)
    present[3:5, 2] = 0.0          # slot 2 missing at two observations
    return stamp_ns, obs, present


def trainer_windows(stamp_ns, obs, present):
    from models.training.data import Normalisation, Run, Samples
    n = len(stamp_ns)
    run = Run(name='case', rate_hz=20.0, labels=np.array([1, 5, 9, 13, 17]), obs=obs,
              present=present, action=np.zeros((n, 40), np.float32), state=np.zeros((n, 10)),
              valid=np.ones(n, bool), meta={}, has_obs=np.ones(n, bool),
              stamp_s=(stamp_ns - stamp_ns[0]).astype(np.float64) * 1e-9)
    ident = Normalisation(np.zeros(10), np.ones(10), np.zeros(30), np.ones(30), np.zeros(40),
                          np.ones(40))
    s = Samples([run], ident, 0, None, WINDOW, SPACING_S, MAX_GAP_S)
    ticks = np.arange(n)[None, :]
    w_obs, w_present = s._observe(np.random.default_rng(0), ticks, np.arange(5)[None, :],
                                  0.0, 0.0, 0.0)
    return w_obs[0], w_present[0]


def build():
    stamp_ns, obs, present = case_inputs()
    w_obs, w_present = trainer_windows(stamp_ns, obs, present)
    return {
        'window': WINDOW, 'spacing_s': SPACING_S, 'max_gap_s': MAX_GAP_S,
        'observations': [{'stamp_ns': int(t), 'values': o.reshape(-1).tolist(),
                          'present': p.tolist()} for t, o, p in zip(stamp_ns, obs, present)],
        'windows': [{'obs': [round(float(v), 6) for v in o], 'present': p.tolist()}
                    for o, p in zip(w_obs, w_present)],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--check', action='store_true',
                    help='compare with the written case instead of writing it')
    args = ap.parse_args()
    case = build()
    if args.check:
        want = json.loads(CASE.read_text())
        for k, (a, b) in enumerate(zip(case['windows'], want['windows'])):
            if a['present'] != b['present'] or not np.allclose(a['obs'], b['obs'], atol=1e-5):
                raise SystemExit(f'window after observation {k} differs from {CASE}')
        if len(case['windows']) != len(want['windows']) or \
                case['observations'] != want['observations']:
            raise SystemExit(f'the case differs from {CASE}')
        print(f'the trainer reproduces {CASE.name}: {len(case["windows"])} windows')
        return
    CASE.parent.mkdir(parents=True, exist_ok=True)
    CASE.write_text(json.dumps(case, indent=1) + '\n')
    print(f'wrote {CASE}')


if __name__ == '__main__':
    main()
