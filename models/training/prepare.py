"""The data of the evaluation protocol (protocol.py), simulated by the node's simulator and
read through the node's own input stage (`denkf extract`).

The synchroniser takes at most eight IMUs (as message_filters' policies), so an all-mount bag is
extracted four times, once per group of one IMU per layer ([1, 5, 9, 13, 17], [2, 6, ...], ...),
each exactly as the node would see that placement, and the four are merged tick by tick into one
run of 20 IMUs (`merge_groups`), from which training draws a placement per sample.
"""
import json
import subprocess
from pathlib import Path

import numpy as np

from . import protocol

# Bags per `denkf extract` call of one group at one rate.
EXTRACT_CALL_BAGS = 32
GROUPS = [[layer * protocol.MOUNTS_PER_LAYER + k + 1 for layer in range(protocol.LAYERS)]
          for k in range(protocol.MOUNTS_PER_LAYER)]


def run_denkf(cmd, what=None):
    """Runs a `denkf` command with its output captured; on failure exits naming it (`what`, else
    the command line) with the end of its stderr."""
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f'{what or " ".join(cmd)} failed:\n{r.stderr[-2000:]}')


def sim(exe, out: Path, rate, seed, seconds, placement=None, pushes=False):
    cmd = [str(exe), 'sim', '--out', str(out), '--rate', str(rate), '--seed', str(seed),
           '--duration', str(seconds)]
    cmd += ['--imu-locations', ','.join(map(str, placement))] if placement else ['--all-mounts']
    cmd += ['--pushes'] if pushes else []
    run_denkf(cmd)
    return out


def prepare(exe: Path, out: Path, train_bags: int, train_seconds: float, test_seconds: float, jobs: int,
            free_motion_bags: int = 0, sets=protocol.DATA_SETS, extra_train_bags: int = 0):
    """The data of the evaluation protocol (protocol.py), simulated by the node's simulator:
    - train: all-mount bags (every sample draws its own placement) at the training rates, a
      quarter extra at 30 Hz for the single-rate models, their per-tick arrays: `M*` in free
      motion (the free-motion model learns from these), `P*` with pushes (the sensor learns to
      follow the arm the IMUs see, not where the pressures alone would put it);
    - calibration: trainable placements with pushes: `C*` at random training rates (the
      filter's inflation and the contact window and threshold are set on them), `R*` a few at
      every training rate (the contact thresholds per rate, `rate_calibration_jobs`);
    - test: every held-out placement at every test rate, with pushes, held-out seeds;
    - `extra_train_bags` more push runs (`Q*`, training rates in turn, run seeds from
      TRAIN_EXTRA_PUSH_SEED_BASE), so that the push runs can grow without changing the names,
      rates and seeds of the first `train_bags` (whose seeds stop below the calibration's);
    - `free_motion_bags` more runs in free motion (`F*`, training rates in turn, one fixed
      placement: only their commands and tip are read) for the free-motion model, whose map from
      40 held pressures to the tip is short of distinct commands, not of time: on the `M*` runs'
      ticks at rest (2.5 s after a change) an MLP fits its training ticks to 1.7 mm and errs by
      13.8 on the others.
    `sets`: which of these to simulate (and extract); the test and calibration bags alone are
    what evaluating or calibrating a shipped model needs.
    """
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    from .protocol import (CALIBRATION_SEED_BASE, FIXED_PLACEMENT, FREE_MOTION_SEED_BASE,
                           HELD_OUT_PLACEMENTS, TEST_RATES_HZ, TEST_SEED_BASE,
                           TRAIN_EXTRA_PUSH_SEED_BASE, TRAIN_PUSH_SEED_BASE, TRAIN_RATES_HZ,
                           TRAIN_SEED_BASE, trainable_placements)
    unknown = set(sets) - set(protocol.DATA_SETS)
    if unknown:
        raise SystemExit(f'unknown data sets {sorted(unknown)}: of {list(protocol.DATA_SETS)}')
    # Bag k's seeds are TRAIN_SEED_BASE + k (M) and TRAIN_PUSH_SEED_BASE + k (P): neither may
    # reach the next set's.
    most = min(TRAIN_PUSH_SEED_BASE - TRAIN_SEED_BASE,
               CALIBRATION_SEED_BASE - TRAIN_PUSH_SEED_BASE)
    if train_bags > most:
        raise SystemExit(f'--train-bags {train_bags}: at most {most}, or the run seeds reach '
                         'another set\'s (add push runs with --extra-train-bags)')
    data = out / 'data'
    jobs_list = []
    rates = [TRAIN_RATES_HZ[k % len(TRAIN_RATES_HZ)] for k in range(train_bags)]
    rates = rates[: train_bags - train_bags // 4] + [30] * (train_bags // 4)
    for k, rate in enumerate(rates if 'train' in sets else []):
        jobs_list.append((data / 'train' / f'M{k:03d}_{rate}hz.mcap', rate, TRAIN_SEED_BASE + k,
                          train_seconds, None, False))
        jobs_list.append((data / 'train' / f'P{k:03d}_{rate}hz.mcap', rate,
                          TRAIN_PUSH_SEED_BASE + k, train_seconds, None, True))
    for k in range(extra_train_bags if 'train' in sets else 0):
        rate = TRAIN_RATES_HZ[k % len(TRAIN_RATES_HZ)]
        jobs_list.append((data / 'train' / f'Q{k:03d}_{rate}hz.mcap', rate,
                          TRAIN_EXTRA_PUSH_SEED_BASE + k, train_seconds, None, True))
    if 'calibration' in sets:
        pick = np.random.default_rng(CALIBRATION_SEED_BASE)
        placements = trainable_placements()
        for k in range(8):
            z = placements[pick.integers(len(placements))]
            rate = TRAIN_RATES_HZ[pick.integers(len(TRAIN_RATES_HZ))]
            jobs_list.append((data / 'calibration' / f'C{k:02d}_{rate}hz.mcap', rate,
                              CALIBRATION_SEED_BASE + k, test_seconds, z, True))
        jobs_list += rate_calibration_jobs(data / 'calibration', test_seconds)
    k = 0
    for name, z in HELD_OUT_PLACEMENTS.items() if 'test' in sets else ():
        for rate in TEST_RATES_HZ:
            jobs_list.append((data / 'test' / f'{name}_{rate}hz.mcap', rate, TEST_SEED_BASE + k,
                              test_seconds, z, True))
            k += 1
    for k in range(free_motion_bags if 'free_motion' in sets else 0):
        rate = TRAIN_RATES_HZ[k % len(TRAIN_RATES_HZ)]
        jobs_list.append((data / 'free_motion' / f'F{k:04d}_{rate}hz.mcap', rate,
                          FREE_MOTION_SEED_BASE + k, train_seconds, FIXED_PLACEMENT, False))
    for d in sets:
        (data / d).mkdir(parents=True, exist_ok=True)
    # A training bag merged into its run and deleted since (to free the disk) is not simulated
    # again: the trainer reads only the merged run.
    merged = out / 'arrays' / 'train'
    todo = [j for j in jobs_list if not j[0].is_file()
            and not (j[0].parent.name == 'train' and (merged / j[0].stem / 'meta.json').is_file())]
    with ThreadPoolExecutor(jobs) as pool:
        for _ in tqdm(pool.map(lambda j: sim(exe, *j), todo), total=len(todo),
                      desc='simulated bags', unit='bag'):
            pass
    if 'train' in sets:
        bags = sorted((data / 'train').glob('*.mcap'))
        extract_all_mounts(exe, bags, out / 'arrays' / 'train', out / 'arrays' / 'parts', jobs)
    if 'free_motion' in sets:
        extract_free_motion(exe, sorted((data / 'free_motion').glob('F*.mcap')),
                            out / 'arrays' / 'train', jobs)


def rate_bag_jobs(out: Path, rates, per_rate: int, seed_base: int, seconds: float):
    """`sim` jobs of `per_rate` bags at each rate (`R<k>_<rate>hz.mcap`, k counting over rates
    in turn): trainable placements drawn in order with `seed_base`, pushes, run seeds
    `seed_base + k`. Bag k is the same at the same rate whatever `per_rate` is."""
    from .protocol import trainable_placements
    pick = np.random.default_rng(seed_base)
    placements = trainable_placements()
    jobs, k = [], 0
    for rate in rates:
        for _ in range(per_rate):
            z = placements[pick.integers(len(placements))]
            jobs.append((out / f'R{k:02d}_{rate}hz.mcap', rate, seed_base + k, seconds, z, True))
            k += 1
    return jobs


def rate_calibration_jobs(out: Path, seconds: float):
    """`sim` jobs of the per-rate calibration bags: RATE_CALIBRATION_BAGS at each training rate,
    run seeds from RATE_CALIBRATION_SEED_BASE (`R*`, `rate_bag_jobs`)."""
    from .protocol import RATE_CALIBRATION_BAGS, RATE_CALIBRATION_SEED_BASE, TRAIN_RATES_HZ
    return rate_bag_jobs(out, TRAIN_RATES_HZ, RATE_CALIBRATION_BAGS, RATE_CALIBRATION_SEED_BASE,
                         seconds)


def extract_free_motion(exe: Path, bags, out: Path, jobs: int):
    """`denkf extract --from-bag` of each free-motion run not extracted yet, into `out/NAME`."""
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm
    todo = [b for b in bags if not (out / b.stem / 'meta.json').is_file()]

    def one(bag):
        run_denkf([str(exe), 'extract', str(bag), '--from-bag', '--out', str(out)],
                  f'denkf extract {bag}')

    with ThreadPoolExecutor(jobs) as pool:
        for _ in tqdm(pool.map(one, todo), total=len(todo), desc='extracted free-motion runs',
                      unit='bag'):
            pass


def extract_all_mounts(exe: Path, bags, out: Path, parts: Path, jobs: int = 1):
    """`denkf extract` of each group of one IMU per layer, then the merged 20-IMU runs: `jobs`
    extractions (one group's bags at one rate each) and merges at a time. A bag merged since it
    was recorded is left as it is, whether or not its parts in `parts` are kept."""
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    def merged_current(bag):
        # Merged after the bag was recorded and after each of its parts still on disk: done,
        # also where the parts were deleted to free the disk.
        merged = out / bag.stem / 'meta.json'
        if not merged.is_file():
            return False
        done = merged.stat().st_mtime
        parts_left = [p for p in (parts / f'g{g}' / bag.stem / 'meta.json'
                                  for g in range(len(GROUPS))) if p.is_file()]
        return all(done >= p.stat().st_mtime for p in [bag, *parts_left])

    def extracted_since(bag, part):
        meta = part / 'meta.json'
        return meta.is_file() and meta.stat().st_mtime >= bag.stat().st_mtime

    bags = [b for b in bags if not merged_current(b)]
    by_rate = {}
    for bag in bags:
        rate = float(bag.stem.rsplit('_', 1)[1].removesuffix('hz'))
        by_rate.setdefault(rate, []).append(bag)
    calls = []   # (command, what it extracts)
    for g, labels in enumerate(GROUPS):
        topics = ','.join(f'/arm/imu/mount_{z:02d}' for z in labels)
        for rate, group in sorted(by_rate.items()):
            todo = [b for b in group if not extracted_since(b, parts / f'g{g}' / b.stem)]
            # A few dozen bags per call, so that the calls share out evenly over the jobs.
            for k in range(0, len(todo), EXTRACT_CALL_BAGS):
                chunk = todo[k:k + EXTRACT_CALL_BAGS]
                calls.append(([str(exe), 'extract', *map(str, chunk), '--out', str(parts / f'g{g}'),
                               '--', '--ros-args', '-p', f'inputs.imu_topics:=[{topics}]',
                               '-p', f'inputs.imu_labels:=[{",".join(map(str, labels))}]',
                               '-p', f'schedule.rate_hz:={rate}'],
                              f'denkf extract of {len(chunk)} bags from {chunk[0].name} '
                              f'(IMUs {labels}, {rate:g} Hz)'))

    def merge(bag):
        merge_groups([parts / f'g{g}' / bag.stem for g in range(len(GROUPS))], out / bag.stem)

    with ThreadPoolExecutor(jobs) as pool:
        for _ in tqdm(pool.map(lambda c: run_denkf(*c), calls), total=len(calls),
                      desc='extractions (one IMU per layer)', unit='call'):
            pass
        for _ in tqdm(pool.map(merge, bags), total=len(bags), desc='merged runs', unit='run'):
            pass


def merge_groups(dirs, out: Path):
    """One run of every group's IMUs: ticks are the node's schedule (the same in every group);
    a tick has an observation when every group's set arrived."""
    metas = [json.loads((d / 'meta.json').read_text()) for d in dirs]
    stamps = [np.load(d / 'stamp_ns.npy') for d in dirs]
    common = stamps[0]
    for s in stamps[1:]:
        common = np.intersect1d(common, s)
    rows = [np.searchsorted(s, common) for s in stamps]
    load = lambda d, name, r: np.load(d / name)[r]  # noqa: E731
    labels = [z for m in metas for z in m['imu_labels']]
    order = np.argsort(labels)
    obs = np.concatenate([load(d, 'obs.npy', r).reshape(len(common), -1, 6)
                          for d, r in zip(dirs, rows)], axis=1)[:, order]
    present = np.concatenate([load(d, 'present.npy', r) for d, r in zip(dirs, rows)],
                             axis=1)[:, order]
    has_obs = np.all([load(d, 'has_obs.npy', r) for d, r in zip(dirs, rows)], axis=0)
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / 'stamp_ns.npy', common)
    np.save(out / 'obs.npy', obs.reshape(len(common), -1).astype(np.float32))
    np.save(out / 'present.npy', present.astype(np.uint8))
    np.save(out / 'has_obs.npy', has_obs.astype(np.uint8))
    for name in ('has_action.npy', 'action.npy', 'state.npy'):
        np.save(out / name, load(dirs[0], name, rows[0]))
    meta = dict(metas[0])
    meta['imu_labels'] = sorted(labels)
    meta['imu_topics'] = [t for m in metas for t in m['imu_topics']]
    meta['imu_topics'] = [meta['imu_topics'][i] for i in order]
    meta['ticks'] = int(len(common))
    meta['merged_from'] = [str(d) for d in dirs]
    (out / 'meta.json').write_text(json.dumps(meta, indent=1) + '\n')


