"""Training data: the per-tick arrays `denkf extract` writes from bags, their normalisation,
and batches of ticks and windows with an IMU placement drawn per sample.

A run is one bag's arrays (see `denkf extract --help`): at each tick of the node's schedule,
the synchronised IMU set (if a new one arrived), the newest pressure command and the ground
truth interpolated at the tick. Bags recorded with all 20 mounts (`denkf sim --all-mounts`)
let every sample take its own one-per-layer placement (never a held-out one, see
protocol.py); a bag with five IMUs gives its own placement. A window is L+1 consecutive ticks
that all have a new set, a command and the truth: x_0..x_L, with y_1..y_L and a_1..a_L (the
step into tick k is driven by the newest command at tick k and corrected with tick k's set, as
the node does).

The state target is the pose (7) and, with the velocity state, the tip's mean velocity over
the last period, (p_k - p_{k-1}) * f_s from consecutive ticks' truth.
"""
import copy
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .protocol import HELD_OUT, LAYERS, layer_of

STD_FLOOR = 1e-4
SLOTS = 5


@dataclass
class Run:
    name: str
    rate_hz: float
    labels: np.ndarray      # [N] mount labels
    obs: np.ndarray         # [T, N, 6] float32
    present: np.ndarray     # [T, N] float32 0/1
    action: np.ndarray      # [T, A] float32 (action unit)
    state: np.ndarray       # [T, S] float64 (NaN where no truth)
    valid: np.ndarray       # [T] bool: new set, command and truth
    meta: dict
    has_obs: np.ndarray     # [T] bool: a new set at the tick
    stamp_s: np.ndarray     # [T] float64 tick times (s)


def with_velocity(pose: np.ndarray, stamp_ns: np.ndarray) -> np.ndarray:
    """[T,7] pose -> [T,10]: the mean velocity over the last period (NaN at the first tick and
    after a tick without truth)."""
    v = np.full((len(pose), 3), np.nan)
    dt = np.diff(stamp_ns.astype(np.float64)) * 1e-9
    v[1:] = (pose[1:, :3] - pose[:-1, :3]) / dt[:, None]
    return np.concatenate([pose, v], axis=1)


def load_run(directory: Path, velocity_state: bool = True) -> Run:
    d = Path(directory)
    meta = json.loads((d / 'meta.json').read_text())
    has_obs = np.load(d / 'has_obs.npy').astype(bool)
    has_action = np.load(d / 'has_action.npy').astype(bool)
    state = np.load(d / 'state.npy')
    if velocity_state:
        state = with_velocity(state, np.load(d / 'stamp_ns.npy'))
    valid = has_obs & has_action & np.isfinite(state).all(axis=1)
    labels = np.asarray(meta['imu_labels'], dtype=np.int64)
    obs = np.load(d / 'obs.npy').reshape(len(valid), len(labels), 6)
    stamp_ns = np.load(d / 'stamp_ns.npy')
    return Run(
        name=d.name,
        rate_hz=float(meta['rate_hz']),
        labels=labels,
        obs=obs,
        present=np.load(d / 'present.npy').astype(np.float32),
        action=np.load(d / 'action.npy'),
        state=state,
        valid=valid,
        meta=meta,
        has_obs=has_obs,
        stamp_s=(stamp_ns - stamp_ns[0]).astype(np.float64) * 1e-9,
    )


def load_runs(directories, velocity_state: bool = True):
    return [load_run(Path(p), velocity_state) for p in directories]


def running_sum(total, rows):
    """`total` [D] plus the rows [K, D] (float64), added one after another: numpy sums a 2-D
    array's rows along axis 0 in order, so the sums of runs taken this way run by run are
    exactly the sum of the runs concatenated."""
    return np.sum(np.concatenate([total[None], np.asarray(rows, dtype=np.float64)]), axis=0)


@dataclass
class Normalisation:
    """Per-dimension z-scores in physical units: model = (physical - mean) / std. The IMU
    statistics are pooled over every mount (6 values, repeated for the 5 slots), so a slot's
    normalisation does not depend on which mount it holds."""
    state_mean: np.ndarray
    state_std: np.ndarray
    obs_mean: np.ndarray
    obs_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray

    @staticmethod
    def fit(runs):
        """The statistics of the valid ticks of `runs` (a sequence of Run, a list or RunParts,
        read one run at a time, twice: the means, then the mean squared deviations, as numpy's
        std does), exactly those of all their valid ticks concatenated."""
        def rows(r):   # state, IMU readings (pooled over the mounts), action
            return (r.state[r.valid], r.obs[r.valid].reshape(-1, 6), r.action[r.valid])
        sums, counts = [None] * 3, [0] * 3
        for r in runs:
            for j, v in enumerate(rows(r)):
                sums[j] = running_sum(np.zeros(v.shape[1]) if sums[j] is None else sums[j], v)
                counts[j] += len(v)
        if not all(counts):
            raise ValueError('no valid tick to fit the normalisation on')
        means = [t / k for t, k in zip(sums, counts)]
        squares = [np.zeros_like(m) for m in means]
        for r in runs:
            deviations = [np.asarray(v, dtype=np.float64) - m for v, m in zip(rows(r), means)]
            squares = [running_sum(q, np.multiply(d, d)) for q, d in zip(squares, deviations)]
        stds = [np.maximum(np.sqrt(q / k), STD_FLOOR) for q, k in zip(squares, counts)]
        (state_mean, obs_mean, action_mean), (state_std, obs_std, action_std) = means, stds
        return Normalisation(state_mean, state_std, np.tile(obs_mean, SLOTS),
                             np.tile(obs_std, SLOTS), action_mean, action_std)

    def to_json(self):
        return {k: getattr(self, k).tolist() for k in self.__dataclass_fields__}

    @staticmethod
    def from_json(d):
        return Normalisation(**{k: np.asarray(v, dtype=np.float64) for k, v in d.items()})

    def to_manifest(self):
        """The manifest's `normalisation` block (models/README.md)."""
        return {name: {'mean': getattr(self, f'{name}_mean').tolist(),
                       'std': getattr(self, f'{name}_std').tolist()}
                for name in ('state', 'obs', 'action')}

    @staticmethod
    def from_manifest(block):
        """The inverse of `to_manifest`."""
        return Normalisation(**{f'{name}_{stat}': np.asarray(block[name][stat], dtype=np.float64)
                                for name in ('state', 'obs', 'action') for stat in ('mean', 'std')})


def split_run(run: Run, validation_share: float):
    """The first (1 - share) of a run's ticks for training, the rest for validation."""
    cut = int(len(run.valid) * (1.0 - validation_share))
    def part(sl):
        return Run(run.name, run.rate_hz, run.labels, run.obs[sl], run.present[sl],
                   run.action[sl], run.state[sl], run.valid[sl], run.meta, run.has_obs[sl],
                   run.stamp_s[sl])
    return part(slice(0, cut)), part(slice(cut, None))


class RunParts:
    """The training (`part` 0) or validation (1) part, `split_run`, of each run directory, loaded
    from disk when indexed: samples built from these hold one run in memory at a time, never all
    of them (each run is read again for each pass over them)."""

    def __init__(self, directories, velocity_state: bool, validation_share: float, part: int):
        self.directories = [Path(d) for d in directories]
        self.velocity_state = velocity_state
        self.validation_share = validation_share
        self.part = part

    def __len__(self):
        return len(self.directories)

    def __getitem__(self, i):
        run = load_run(self.directories[i], self.velocity_state)
        return split_run(run, self.validation_share)[self.part]

    def __iter__(self):
        return (self[i] for i in range(len(self)))


@dataclass
class RunInfo:
    """What samples keep of a run once its ticks are in their arrays."""
    name: str
    rate_hz: float
    labels: np.ndarray      # [N] mount labels
    valid: np.ndarray       # [T] bool
    lacks_imu: bool         # some observation without one of the N IMUs
    dims: tuple             # (N, A, S): IMUs, action and state sizes

    @staticmethod
    def of(run: Run):
        return RunInfo(run.name, run.rate_hz, run.labels, run.valid.copy(),
                       bool(np.any(run.present[run.has_obs] < 0.5)),
                       (len(run.labels), run.action.shape[1], run.state.shape[1]))


class PlacementSampler:
    """Per run, the column indices of a placement: a one-per-layer placement not held out
    drawn from the run's mounts, or the run's own five IMUs, or one fixed placement."""

    def __init__(self, runs, fixed=None):
        self.choices = []
        for r in runs:
            labels = [int(z) for z in r.labels]
            if fixed is not None:
                missing = [z for z in fixed if z not in labels]
                if missing:
                    raise ValueError(f'{r.name}: no IMU at mounts {missing} for the fixed placement')
                self.choices.append([np.array([labels.index(z) for z in fixed])])
            elif len(labels) == SLOTS:
                self.choices.append([np.arange(SLOTS)])
            else:
                by_layer = [[i for i, z in enumerate(labels) if layer_of(z) == l]
                            for l in range(LAYERS)]
                if any(not b for b in by_layer):
                    raise ValueError(f'{r.name}: a layer without an IMU in {labels}')
                self.choices.append(by_layer)


def history(has_obs: np.ndarray, window: int) -> np.ndarray:
    """[T, W] tick indices of the W most recent observations at or before each tick, the newest
    last (-1: none yet): the window the node's sensor model sees at that tick."""
    obs_ticks = np.nonzero(has_obs)[0]
    newest = np.searchsorted(obs_ticks, np.arange(len(has_obs)), side='right') - 1
    k = newest[:, None] - np.arange(window - 1, -1, -1)[None, :]
    out = np.where(k >= 0, obs_ticks[np.clip(k, 0, None)] if len(obs_ticks) else -1, -1)
    return out.astype(np.int64)


# Two window times closer than this are the same instant (tick stamps are whole nanoseconds).
SNAP_S = 1e-6


OBS_STORAGE = ('float32', 'float16')


def window_time(config):
    """(spacing_s, max_gap_s) of a config's window fixed in time (`obs_window_spacing_s`,
    `obs_window_max_gap_s`, default 0.5 s), spacing None for the last W observations."""
    spacing = config.get('obs_window_spacing_s')
    return (None if spacing is None else float(spacing),
            float(config.get('obs_window_max_gap_s', 0.5)))


def timed_history(has_obs: np.ndarray, stamp_s: np.ndarray, window: int, spacing_s: float,
                  max_gap_s: float, holds=None):
    """The window fixed in time: entry j of tick k's window (newest last) is the observation
    interpolated at t_n - (W - 1 - j) * spacing_s, t_n the time of the newest observation at or
    before tick k. Returns (older [T, W], newer [T, W], weight [T, W]): the entry is
    (1 - weight) * obs[older] + weight * obs[newer], present where both are (an entry within
    SNAP_S of an observation's time is that observation, weight 0); -1 where no observation
    pair brackets the time within max_gap_s (before the first observation, across a gap).
    `holds` [T] (bool): only those observations bracket the times (an IMU's, where some lack
    it); t_n stays the newest observation's."""
    t = len(has_obs)
    none = np.full((t, window), -1, dtype=np.int64)
    anchor_ticks = np.nonzero(has_obs)[0]
    obs_ticks = anchor_ticks if holds is None else np.nonzero(has_obs & holds)[0]
    if len(obs_ticks) == 0:
        return none, none.copy(), np.zeros((t, window))
    t_obs = stamp_s[obs_ticks]
    anchor = np.searchsorted(anchor_ticks, np.arange(t), side='right') - 1   # [T] into anchor_ticks
    newest = anchor if holds is None else \
        np.searchsorted(obs_ticks, np.arange(t), side='right') - 1          # [T] into obs_ticks
    lag = (window - 1 - np.arange(window))[None, :] * spacing_s              # [1, W]
    q = stamp_s[anchor_ticks[np.clip(anchor, 0, None)]][:, None] - lag       # [T, W]
    i0 = np.searchsorted(t_obs, q + SNAP_S, side='right') - 1                # last at or before q
    i0 = np.minimum(i0, newest[:, None])
    i1 = np.minimum(i0 + 1, newest[:, None])
    t0 = t_obs[np.clip(i0, 0, None)]
    t1 = t_obs[np.clip(i1, 0, None)]
    snap = np.abs(q - t0) <= SNAP_S
    weight = np.where(snap | (i1 == i0), 0.0, (q - t0) / np.maximum(t1 - t0, 1e-12))
    ok = (i0 >= 0) & (anchor[:, None] >= 0) & (snap | ((t1 - t0) <= max_gap_s)) & \
        (snap | (i1 > i0))
    older = np.where(ok, obs_ticks[np.clip(i0, 0, None)], -1)
    newer = np.where(ok & ~snap, obs_ticks[np.clip(i1, 0, None)], older)
    return older.astype(np.int64), newer.astype(np.int64), np.where(ok, weight, 0.0)


def timed_history_by_imu(has_obs: np.ndarray, present: np.ndarray, stamp_s: np.ndarray,
                         window: int, spacing_s: float, max_gap_s: float):
    """timed_history for each IMU column of `present` [T, N], bracketed by the observations
    that hold it (an IMU missing from one observation is interpolated between its neighbours
    there, as the node's window does): (older, newer, weight), each [T, W, N]."""
    per_imu = [timed_history(has_obs, stamp_s, window, spacing_s, max_gap_s,
                             holds=present[:, k] > 0.5) for k in range(present.shape[1])]
    return tuple(np.stack([h[i] for h in per_imu], axis=-1) for i in range(3))


def window_histories(run: Run, window: int, spacing_s, max_gap_s: float, by_imu: bool):
    """(older, newer, weight) of each tick's window in `run`: the last W observations
    (`spacing_s` None; newer = older, weight 0), or the window fixed in time, IMU by IMU
    ([T, W, N]) or for all IMUs at once ([T, W])."""
    if spacing_s is None:
        h = history(run.has_obs, window)
        return h, h, np.zeros(h.shape)
    if by_imu:
        return timed_history_by_imu(run.has_obs, run.present, run.stamp_s, window, spacing_s,
                                    max_gap_s)
    return timed_history(run.has_obs, run.stamp_s, window, spacing_s, max_gap_s)


class Samples:
    """The valid ticks and windows of some runs as normalised tensors, gathered on demand with a
    placement drawn per sample (memory stays that of the runs' ticks). Each tick's observation is
    the window of the last `obs_window` observations (W entries of 5 IMUs, the newest last).

    `runs`: a sequence of Run (a list, or RunParts loading each from disk), read twice: once for
    the sizes, once to write each run's ticks into arrays allocated once for all of them. No run
    is kept: the samples hold their arrays and a RunInfo per run."""

    def __init__(self, runs, norm: Normalisation, length: int, fixed_placement=None,
                 obs_window: int = 1, spacing_s=None, max_gap_s: float = 0.5,
                 obs_storage: str = 'float32'):
        self.window = obs_window
        # A window fixed in time (entries spacing_s apart, interpolated) or, None, the last W
        # observations.
        self.spacing_s = spacing_s
        self.info = [RunInfo.of(runs[i]) for i in range(len(runs))]
        if not self.info:
            raise ValueError('no runs to sample from')
        dims = {i.dims for i in self.info}
        if len(dims) != 1:
            raise ValueError(f'runs with different IMU, action or state sizes {sorted(dims)}')
        n_imu, n_action, n_state = dims.pop()
        self.sampler = PlacementSampler(self.info, fixed_placement)
        lengths = np.array([len(i.valid) for i in self.info], dtype=np.int64)
        self.run_first = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        total = int(lengths.sum())
        # A window fixed in time is built IMU by IMU where some observation lacks an IMU (the
        # histories [T, W, N] then); where every observation holds them all, once for all
        # ([T, W]: the same windows, a twentieth of the memory).
        by_imu = spacing_s is not None and any(i.lacks_imu for i in self.info)
        hist_shape = (total, obs_window, n_imu) if by_imu else (total, obs_window)
        # Runs end to end; one extra zero row that the absent window entries (-1) point at.
        # The 0/1 presence as bytes and the tick indices in 32 bits (a sixth less memory than
        # float32 and int64, nothing lost): the arrays hold every tick of the runs.
        if total + 1 > np.iinfo(np.int32).max:
            raise ValueError(f'{total} ticks: more than 32-bit window indices reach')
        self.state = np.empty((total, n_state), np.float32)
        # The normalised IMU readings, the largest array, in float32 or, `obs_storage` float16,
        # in half the memory (a relative rounding of 2^-11, far below the IMUs' noise); the
        # windows drawn from them are float32 either way.
        if obs_storage not in OBS_STORAGE:
            raise ValueError(f'obs_storage {obs_storage!r}: one of {OBS_STORAGE}')
        self.obs = np.zeros((total + 1, n_imu, 6), np.dtype(obs_storage))
        self.present = np.zeros((total + 1, n_imu), np.uint8)
        self.action = np.empty((total, n_action), np.float32)
        self.hist = np.empty(hist_shape, np.int32)
        self.hist_newer = np.empty(hist_shape, np.int32)
        self.hist_weight = np.empty(hist_shape, np.float32)
        obs_mean, obs_std = norm.obs_mean[:6], norm.obs_std[:6]
        for i, offset in enumerate(self.run_first):
            r = runs[i]
            rows = slice(offset, offset + len(r.valid))
            # Each normalised in float64 and stored as float32 (the readings in `obs_storage`).
            self.state[rows] = (np.nan_to_num(r.state) - norm.state_mean) / norm.state_std
            self.obs[rows] = (r.obs - obs_mean) / obs_std
            if not np.isin(r.present, (0.0, 1.0)).all():
                raise ValueError(f'{r.name}: presence other than 0 and 1')
            self.present[rows] = r.present
            self.action[rows] = (r.action - norm.action_mean) / norm.action_std
            h, h1, w1 = window_histories(r, obs_window, spacing_s, max_gap_s, by_imu)
            self.hist[rows] = np.where(h >= 0, h + offset, -1)
            self.hist_newer[rows] = np.where(h1 >= 0, h1 + offset, -1)
            self.hist_weight[rows] = w1
        self.ticks = [np.nonzero(info.valid)[0] + offset
                      for info, offset in zip(self.info, self.run_first)]
        self.labels = np.stack([i.labels for i in self.info])
        self.run_of = np.repeat(np.arange(len(self.info)), lengths)
        self.rates = np.array([i.rate_hz for i in self.info], dtype=np.float64)
        self.all_ticks = np.concatenate(self.ticks)
        # Runs are drawn by their duration, not their tick count, so that every rate weighs
        # the same per second of data (a 5 Hz run has a tenth of a 50 Hz run's ticks).
        self._seconds = lengths / self.rates
        self._tick_index = self._by_duration([len(t) for t in self.ticks], self._seconds)
        self._set_windows(length)

    def _set_windows(self, length):
        """The windows of `length` steps: their first ticks, per run and in all."""
        self.length = length
        self.starts = []
        for r, offset in zip(self.info, self.run_first):
            t = len(r.valid)
            c = np.concatenate([[0], np.cumsum(r.valid.astype(np.int64))])
            n = t - length
            ok = np.nonzero(c[length + 1:length + 1 + n] - c[:n] == length + 1)[0] if n > 0 \
                else np.zeros(0, dtype=np.int64)
            self.starts.append(ok + offset)
        self.all_starts = np.concatenate(self.starts)
        self.window_weights = np.array([len(s) for s in self.starts], dtype=np.float64)
        self._start_index = self._by_duration([len(s) for s in self.starts], self._seconds)
        if self.window_weights.sum() == 0:
            raise ValueError(f'no window of {length + 1} valid ticks in the runs')

    def with_length(self, length):
        """The same runs with windows of `length` steps, sharing every array with these samples
        (a second copy would hold the runs' ticks twice)."""
        other = copy.copy(self)
        other._set_windows(length)
        return other

    @staticmethod
    def _by_duration(counts, seconds):
        counts = np.asarray(counts, dtype=np.int64)
        p = np.where(counts > 0, seconds, 0.0)
        return np.concatenate([[0], np.cumsum(counts)[:-1]]), counts, p / p.sum()

    def _draw(self, rng, index, size):
        first, counts, p = index
        runs = rng.choice(len(counts), size=size, p=p)
        return first[runs] + (rng.random(size) * counts[runs]).astype(np.int64)

    def window_count(self):
        return int(self.window_weights.sum())

    def _draw_columns(self, rng, runs):
        """[B,5] placement columns for samples of `runs`, vectorised over samples."""
        out = np.zeros((len(runs), SLOTS), dtype=np.int64)
        for i in np.unique(runs):
            rows = np.nonzero(runs == i)[0]
            c = self.sampler.choices[i]
            if len(c) == 1:
                out[rows] = c[0]
                continue
            labels = self.labels[i]
            todo = rows
            while len(todo):
                cols = np.stack([np.asarray(b)[rng.integers(len(b), size=len(todo))] for b in c],
                                axis=1)
                held = np.array([tuple(int(z) for z in labels[k]) in HELD_OUT for k in cols])
                out[todo[~held]] = cols[~held]
                todo = todo[held]
        return out

    @staticmethod
    def _entries(a, ticks, cols):
        """The window histories `a` at `ticks` [B, n] for the placement columns `cols` [B, 5]:
        [B, n, W, 5] where they are IMU by IMU ([T, W, N]), else [B, n, W, 1]."""
        if a.ndim == 2:
            return a[ticks][..., None]
        w = np.arange(a.shape[1])[None, None, :, None]
        return a[ticks[:, :, None, None], w, cols[:, None, None, :]]

    def _observe(self, rng, ticks, cols, drop_window, drop_tick, truncate):
        """Windows at `ticks` [B, n] for placements `cols` [B, 5]: obs [B, n, W*30] and
        present [B, n, W*5], with the augmentations: one IMU missing throughout a sample
        (`drop_window`), single entries missing (`drop_tick`), and, for a share `truncate` of
        the samples, a window cut short (the first updates after a reset)."""
        b, n = ticks.shape
        w = self.window
        rows = self._entries(self.hist, ticks, cols)                    # [B, n, W, 1 or 5]
        c = cols[:, None, None, :]                                      # [B, 1, 1, 5]
        obs = self.obs[rows, c].astype(np.float32)                      # [B, n, W, 5, 6]
        present = self.present[rows, c].astype(np.float32) * (rows >= 0)  # [B, n, W, 5]
        if self.spacing_s is not None:
            # The entry between two observations (of its IMU): blended, present where both are.
            rows1 = self._entries(self.hist_newer, ticks, cols)
            wt = self._entries(self.hist_weight, ticks, cols)[..., None]  # [B, n, W, 1 or 5, 1]
            obs = (1.0 - wt) * obs + wt * self.obs[rows1, c].astype(np.float32)
            present = present * self.present[rows1, c]
        if drop_window > 0:
            hit = np.nonzero(rng.random(b) < drop_window)[0]
            present[hit, :, :, rng.integers(SLOTS, size=len(hit))] = 0.0
        if drop_tick > 0:
            present *= rng.random(present.shape) >= drop_tick
        if truncate > 0 and w > 1:
            cut = np.nonzero(rng.random(b) < truncate)[0]
            keep = rng.integers(1, w, size=len(cut))
            for j, k in zip(cut, keep):
                present[j, :, : w - k, :] = 0.0
        obs = obs * present[..., None]
        return (obs.reshape(b, n, w * SLOTS * 6).astype(np.float32),
                present.reshape(b, n, w * SLOTS).astype(np.float32))

    def windows(self, rng, size, drop_window=0.0, drop_tick=0.0, fixed=None):
        """(state [B,L+1,S], obs [B,L,W*30], present [B,L,W*5], action [B,L,A], labels [B,5],
        rate [B,1]); `fixed`: (run, start) pairs instead of random windows."""
        if fixed is not None:
            starts = np.array([s for _, s in fixed], dtype=np.int64)
        else:
            starts = self.all_starts[self._draw(rng, self._start_index, size)]
        runs = self.run_of[starts]
        k = starts[:, None] + np.arange(self.length + 1)[None, :]
        cols = self._draw_columns(rng, runs)
        obs, present = self._observe(rng, k[:, 1:], cols, drop_window, drop_tick, 0.0)
        labels = self.labels[runs[:, None], cols].astype(np.float32)
        rate = self.rates[runs][:, None].astype(np.float32)
        return tuple(torch.from_numpy(np.ascontiguousarray(x)) for x in (
            self.state[k], obs, present, self.action[k[:, 1:]], labels, rate))

    def fixed_windows(self, count, stride):
        """Evenly spread windows for validation: (run, start) pairs."""
        pairs = [(i, s) for i, st in enumerate(self.starts) for s in st[::stride]]
        step = max(1, len(pairs) // count)
        return pairs[::step][:count]

    def ticks_batch(self, rng, size, drop_window=0.0, drop_tick=0.0, truncate=0.05,
                    action_lags_s=None, pick=None):
        """(x [B,S], y [B,W*30], present [B,W*5], labels [B,5], rate [B,1], action [B,A]) of
        random valid ticks (the action: the newest pressure command at the tick, or with
        `action_lags_s` the commands in effect at those lags, [B, L*A]); `pick`: these ticks
        (indices into the samples' arrays, e.g. of `ticks`) instead of random ones."""
        if pick is None:
            pick = self.all_ticks[self._draw(rng, self._tick_index, size)]
        runs = self.run_of[pick]
        cols = self._draw_columns(rng, runs)
        obs, present = self._observe(rng, pick[:, None], cols, drop_window, drop_tick, truncate)
        labels = self.labels[runs[:, None], cols].astype(np.float32)
        rate = self.rates[runs][:, None].astype(np.float32)
        action = self.action[pick] if action_lags_s is None else lagged_commands(
            self.action, pick, self.run_first[runs], self.rates[runs], action_lags_s)
        return tuple(torch.from_numpy(np.ascontiguousarray(x)) for x in (
            self.state[pick], obs[:, 0], present[:, 0], labels, rate, action))

    def free_motion_batch(self, rng, size, lags_s):
        """(commands [B, L*A], position [B, 3]) of random valid ticks: the normalised commands in
        effect at each lag before the tick (`round(lag * f_s)` ticks back, clamped at the run's
        start, as the node's command history does), the normalised tip position."""
        pick = self.all_ticks[self._draw(rng, self._tick_index, size)]
        runs = self.run_of[pick]
        commands = lagged_commands(self.action, pick, self.run_first[runs], self.rates[runs], lags_s)
        return (torch.from_numpy(commands),
                torch.from_numpy(np.ascontiguousarray(self.state[pick, :3])))


def lagged_commands(action, pick, first, rates, lags_s):
    """[B, L*A] the commands in effect at each lag before the ticks `pick` (rows of `action`):
    `round(lag * f_s)` ticks back, clamped at the run's first tick `first`, as the node's command
    history does."""
    back = np.round(np.asarray(lags_s)[None, :] * rates[:, None]).astype(np.int64)
    idx = np.maximum(pick[:, None] - back, first[:, None])
    return np.ascontiguousarray(action[idx].reshape(len(pick), -1))


class FreeMotionSamples:
    """Commands and tip positions of runs without contact, for the free-motion model: only their
    actions, truth and rate are loaded (normalised with the model's statistics)."""

    def __init__(self, directories, norm: Normalisation):
        actions, positions, rates, first, ticks = [], [], [], [], []
        offset = 0
        for d in directories:
            d = Path(d)
            meta = json.loads((d / 'meta.json').read_text())
            state = np.load(d / 'state.npy')
            action = np.load(d / 'action.npy')
            ok = np.isfinite(state[:, :3]).all(axis=1) & np.load(d / 'has_action.npy').astype(bool)
            actions.append(((action - norm.action_mean) / norm.action_std).astype(np.float32))
            positions.append(((np.nan_to_num(state[:, :3]) - norm.state_mean[:3])
                              / norm.state_std[:3]).astype(np.float32))
            rates.append(float(meta['rate_hz']))
            first.append(offset)
            ticks.append(np.nonzero(ok)[0] + offset)
            offset += len(state)
        self.action = np.concatenate(actions)
        self.position = np.concatenate(positions)
        self.rates = np.asarray(rates)
        self.run_first = np.asarray(first, dtype=np.int64)
        self.ticks = ticks
        self.run_of = np.concatenate([np.full(len(a), i) for i, a in enumerate(actions)])
        # Runs drawn by duration, as Samples does.
        counts = np.array([len(t) for t in ticks])
        seconds = np.array([len(a) / r for a, r in zip(actions, rates)])
        self.p = np.where(counts > 0, seconds, 0.0) / np.where(counts > 0, seconds, 0.0).sum()

    def free_motion_batch(self, rng, size, lags_s):
        """As `Samples.free_motion_batch`."""
        runs = rng.choice(len(self.ticks), size=size, p=self.p)
        pick = np.array([self.ticks[r][rng.integers(len(self.ticks[r]))] for r in runs])
        commands = lagged_commands(self.action, pick, self.run_first[runs], self.rates[runs], lags_s)
        return (torch.from_numpy(commands),
                torch.from_numpy(np.ascontiguousarray(self.position[pick])))

    def split(self, validation_share):
        """(train, validation) views: each run's last share of ticks validates."""
        tr, va = copy.copy(self), copy.copy(self)
        tr.ticks, va.ticks = [], []
        for t in self.ticks:
            cut = int(len(t) * (1.0 - validation_share))
            tr.ticks.append(t[:cut])
            va.ticks.append(t[cut:])
        for part in (tr, va):
            counts = np.array([len(t) for t in part.ticks], dtype=np.float64)
            part.p = self.p * (counts > 0)
            part.p = part.p / part.p.sum()
        return tr, va
