"""Training data: the per-tick arrays `denkf extract` writes from bags, their normalisation,
and fixed-length windows for training through the filter.

A run is one bag's arrays (see `denkf extract --help`): at each tick of the node's schedule,
the synchronised IMU set (if a new one arrived), the newest pressure command and the ground
truth interpolated at the tick. A window is L+1 consecutive ticks that all have a new set, a
command and the truth: x_0..x_L, with y_1..y_L and a_1..a_L (the step into tick k is driven by the newest command at
tick k and corrected with tick k's set, as the node does).
"""
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

STD_FLOOR = 1e-4


@dataclass
class Run:
    name: str
    rate_hz: float
    labels: np.ndarray      # [N] mount labels
    obs: np.ndarray         # [T, 6N] float32
    present: np.ndarray     # [T, N] float32 0/1
    action: np.ndarray      # [T, A] float32 (action unit)
    state: np.ndarray       # [T, 7] float64 (NaN where no truth)
    valid: np.ndarray       # [T] bool: new set, command and truth
    meta: dict


def load_run(directory: Path) -> Run:
    d = Path(directory)
    meta = json.loads((d / 'meta.json').read_text())
    has_obs = np.load(d / 'has_obs.npy').astype(bool)
    has_action = np.load(d / 'has_action.npy').astype(bool)
    state = np.load(d / 'state.npy')
    valid = has_obs & has_action & np.isfinite(state).all(axis=1)
    return Run(
        name=d.name,
        rate_hz=float(meta['rate_hz']),
        labels=np.asarray(meta['imu_labels'], dtype=np.float32),
        obs=np.load(d / 'obs.npy'),
        present=np.load(d / 'present.npy').astype(np.float32),
        action=np.load(d / 'action.npy'),
        state=state,
        valid=valid,
        meta=meta,
    )


def load_runs(directories):
    return [load_run(Path(p)) for p in directories]


@dataclass
class Normalisation:
    """Per-dimension z-scores in physical units: model = (physical - mean) / std."""
    state_mean: np.ndarray
    state_std: np.ndarray
    obs_mean: np.ndarray
    obs_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray

    @staticmethod
    def fit(runs):
        def stats(x):
            mean = x.mean(axis=0)
            std = np.maximum(x.std(axis=0), STD_FLOOR)
            return mean.astype(np.float64), std.astype(np.float64)
        s = np.concatenate([r.state[r.valid] for r in runs])
        o = np.concatenate([r.obs[r.valid] for r in runs]).astype(np.float64)
        a = np.concatenate([r.action[r.valid] for r in runs]).astype(np.float64)
        return Normalisation(*stats(s), *stats(o), *stats(a))

    def to_json(self):
        return {k: getattr(self, k).tolist() for k in self.__dataclass_fields__}

    @staticmethod
    def from_json(d):
        return Normalisation(**{k: np.asarray(v, dtype=np.float64) for k, v in d.items()})


def split_run(run: Run, validation_share: float):
    """The first (1 - share) of a run's ticks for training, the rest for validation."""
    cut = int(len(run.valid) * (1.0 - validation_share))
    def part(sl):
        return Run(run.name, run.rate_hz, run.labels, run.obs[sl], run.present[sl],
                   run.action[sl], run.state[sl], run.valid[sl], run.meta)
    return part(slice(0, cut)), part(slice(cut, None))


class Windows:
    """The windows of L+1 valid ticks of some runs, gathered on demand from the runs' normalised
    arrays (memory stays that of the runs, whatever L and the number of windows)."""

    def __init__(self, runs, norm: Normalisation, length: int, stride: int = 1):
        self.length = length
        states, obs, present, action, labels, rates, starts = [], [], [], [], [], [], []
        offset = 0
        for r in runs:
            t = len(r.valid)
            v = r.valid.astype(np.int64)
            c = np.concatenate([[0], np.cumsum(v)])
            n = t - length
            if n > 0:
                ok = np.nonzero(c[length + 1:length + 1 + n] - c[:n] == length + 1)[0][::stride]
                starts.append(ok + offset)
            states.append(((np.nan_to_num(r.state) - norm.state_mean) / norm.state_std)
                          .astype(np.float32))
            obs.append(((r.obs - norm.obs_mean) / norm.obs_std).astype(np.float32))
            present.append(r.present.astype(np.float32))
            action.append(((r.action - norm.action_mean) / norm.action_std).astype(np.float32))
            labels.append(np.broadcast_to(r.labels, (t, len(r.labels))).astype(np.float32))
            rates.append(np.full((t, 1), r.rate_hz, dtype=np.float32))
            offset += t
        self.starts = torch.from_numpy(np.concatenate(starts)) if starts else torch.zeros(0)
        if len(self.starts) == 0:
            raise ValueError(f'no window of {length + 1} valid ticks in the runs')
        self.state = torch.from_numpy(np.concatenate(states))
        self.obs = torch.from_numpy(np.concatenate(obs))
        self.present = torch.from_numpy(np.concatenate(present))
        self.action = torch.from_numpy(np.concatenate(action))
        self.labels = torch.from_numpy(np.concatenate(labels))
        self.rate = torch.from_numpy(np.concatenate(rates))

    def __len__(self):
        return len(self.starts)

    def batch(self, idx):
        """(state [B,L+1,S], obs [B,L,30], present [B,L,5], action [B,L,A], labels [B,5],
        rate [B,1]) of windows `idx`."""
        s = self.starts[idx]
        k = s[:, None] + torch.arange(self.length + 1)[None, :]
        return (self.state[k], self.obs[k[:, 1:]], self.present[k[:, 1:]],
                self.action[k[:, 1:]], self.labels[s], self.rate[s])
