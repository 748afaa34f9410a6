"""Training of one model: staged pre-training of the modules, then end-to-end training through
the differentiable filter with the paper's intermediate losses.

Stages, in order (each resumable from the checkpoint):
  sensor       s(y, Z) -> x, MSE, a placement drawn per sample, random IMU drop-outs
  transition   open-loop rollouts of f over windows from the true x_0, MSE at every step
  noise        r(features) as the variance of the sensor's error (Gaussian NLL); with
               `noise_form: calibrated` r = r0 * factor(features), r0 the sensor's squared error
               rescaled after the stage so that e^2 / r averages 1 on held-out time
  free_motion  g(commands at fixed lags) -> position, MSE (the contact score's reference; its
               error std in free motion, measured on the validation ticks, is the score's unit);
               with `free_motion_std: per_step` also its per-step error std (NLL, detached)
  end_to_end   the DEnKF over windows: MSE(xhat) + MSE(mean f) + MSE(mean s) + MSE(mean h(f));
               with `end_to_end_filter` dekf or dpf the paper's baseline filter instead
               (baselines.py), the same losses, and the transition's process noise sigma
               learned in the loop (the dEKF's Q and the DPF's process noise);
               `end_to_end_frozen` names modules the stage leaves as they are
Before the end-to-end stage the checkpoint is also kept as `checkpoint-modular.pt`: the modules
as pre-trained one by one, exportable as they are (the end-to-end stage's ablation).
A config with `init_from` ({config, checkpoint}) starts from that run's checkpoint (trained first
when missing), or with `init_from` ({model}) from an exported model directory (from_model.py),
and trains on every stage it gives steps (e.g. the sensor with its labels one-hot).
All in normalised units, AdamW with a cosine learning-rate decay per stage. One seed makes a
run reproducible (CPU, fixed thread count). The learning curves (training loss, and the
validation loss every `validate_every` steps) go into the checkpoint and the manifest.
"""
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .data import OBS_STORAGE, FreeMotionSamples, Normalisation, RunParts, Samples, window_time
from .protocol import run_number
from .baselines import ekf_window, pf_window
from .enkf import filter_window
from .nets import DenkfNets, convert_label_code, draw_masks

# The NLL term's weight beside g's MSE (the std head's own gradient only).
FREE_MOTION_NLL_WEIGHT = 0.1
STAGES = ('sensor', 'transition', 'noise', 'free_motion', 'end_to_end')
# The filters the end-to-end stage can train through (the node's estimator names).
END_TO_END_FILTERS = ('denkf', 'dekf', 'dpf')


# The validation batches' seed, and the ticks of the sensor's and noise model's validation
# batch: one batch of 2048 moved the sensor's loss by up to 25% from one draw to the next (8192:
# 12%), and a seed per run made the curves of two runs incomparable.
VALIDATION_SEED = 20261207
VALIDATION_TICKS = 8192


class RateWeight:
    """A weight per sampling rate (the training runs come at a few distinct rates)."""

    def __init__(self, rates_hz, weights):
        self.rates_hz = torch.as_tensor(rates_hz, dtype=torch.float32)
        self.weights = torch.as_tensor(weights, dtype=torch.float32)

    @staticmethod
    def inverse_mean(rate_hz, error):
        """w_r = 1 / mean(error at rate r), scaled to average 1 over the rates present."""
        rates = torch.unique(rate_hz)
        inverse = torch.stack([1.0 / error[rate_hz == r].mean() for r in rates])
        return RateWeight(rates, inverse / inverse.mean())

    def of(self, rate_hz):
        """[B] the weight of each tick's rate ([B,1] or [B]); 1 for a rate not weighed."""
        r = rate_hz.reshape(-1, 1)
        hit = r == self.rates_hz[None, :]
        return torch.where(hit.any(dim=1), (hit * self.weights[None, :]).sum(dim=1), 1.0)

    def to_json(self):
        return {f'{float(r):g}': round(float(w), 4) for r, w in zip(self.rates_hz, self.weights)}


def resolve_runs(patterns, root: Path):
    """The extracted runs under `root` that `patterns` name, each pattern's in name order.

    A pattern is a glob (`"P*hz"`) or `{"glob": "Q*hz", "numbered_below": 1920}`: the glob's runs
    numbered 0-1919 only, so that a config names exactly the runs it trained on also where more
    have been prepared since (`Q1000`-`Q1919` sort among `Q100`-`Q191`, which a glob cannot cut)."""
    dirs = []
    for pattern in patterns:
        if isinstance(pattern, dict) and set(pattern) != {'glob', 'numbered_below'}:
            raise SystemExit(f'run pattern {pattern}: a glob, or {{"glob": ..., '
                             '"numbered_below": N} with exactly those keys')
        glob, below = ((pattern['glob'], int(pattern['numbered_below']))
                       if isinstance(pattern, dict) else (pattern, None))
        try:
            found = sorted(p for p in root.glob(glob) if (p / 'meta.json').is_file()
                           and (below is None or run_number(p.name) < below))
        except ValueError as e:
            raise SystemExit(f'{root / glob}: {e}') from None
        if not found:
            raise SystemExit(f'no extracted run matches {root / glob}'
                             + (f' numbered below {below}' if below is not None else '')
                             + ' (run `python -m models.training prepare` first)')
        dirs.extend(found)
    return dirs


def position_mae_mm(pred, truth, norm: Normalisation):
    """Mean Euclidean position error (mm) of model-unit states [..., S]."""
    std = torch.tensor(norm.state_std[:3], dtype=torch.float32)
    d = (pred[..., :3] - truth[..., :3]) * std
    return float(d.norm(dim=-1).mean() * 1000.0)


def orientation_error(pred, truth, norm: Normalisation):
    """Mean angle (rad) between the model-unit states' quaternions."""
    mean = torch.tensor(norm.state_mean[3:7], dtype=torch.float32)
    std = torch.tensor(norm.state_std[3:7], dtype=torch.float32)
    qp = pred[..., 3:7] * std + mean
    qt = truth[..., 3:7] * std + mean
    qp = qp / qp.norm(dim=-1, keepdim=True)
    qt = qt / qt.norm(dim=-1, keepdim=True)
    dot = (qp * qt).sum(-1).abs().clamp(max=1.0)
    return float((2.0 * torch.acos(dot)).mean())


class Trainer:
    def __init__(self, config: dict, data_root: Path, out_dir: Path):
        self.config = config
        self.out_dir = out_dir
        self.seed = int(config['seed'])
        torch.manual_seed(self.seed)
        np.random.seed(self.seed % (2 ** 32))
        self.rng = np.random.default_rng(self.seed)
        velocity = bool(config.get('velocity_state', True))
        # `sample_obs_storage` float16 halves the largest array (data.Samples), so that more
        # runs fit in memory; refused here, before the runs are read, if unknown.
        self.obs_storage = config.get('sample_obs_storage', 'float32')
        if self.obs_storage not in OBS_STORAGE:
            raise SystemExit(f'sample_obs_storage {self.obs_storage!r}: one of {OBS_STORAGE}')
        dirs = resolve_runs(config['train_runs'], data_root)
        self.run_names = [d.name for d in dirs]
        fixed = config.get('fixed_placement')
        self.fixed = tuple(fixed) if fixed else None
        # Each run's first ticks train, its last validate (`split_run`); the runs are read from
        # disk one at a time, so that only the samples' arrays stay in memory.
        share = config.get('validation_share', 0.1)
        train_runs, val_runs = (RunParts(dirs, velocity, share, part) for part in (0, 1))
        # A continuation trains in its start's units; a fresh run in its data's. The samples are
        # built once, in those units.
        start_path = init_checkpoint(config, out_dir.parent) if config.get('init_from') else None
        start_ck = torch.load(start_path, weights_only=False) if start_path else None
        self.norm = (Normalisation.from_json(start_ck['norm']) if start_ck
                     else Normalisation.fit(train_runs))
        length = int(config['window'])
        long = int(config.get('end_to_end_window', length))
        w = int(config.get('obs_window', 1))
        self.build_samples(train_runs, val_runs, length, long, w)
        self.trained = {
            'rates_hz': sorted({float(f) for f in self.train.rates}, reverse=True),
            'imu_labels': self.trained_placements(self.train.info),
        }
        self.nets = DenkfNets.from_config(config)
        start = config.get('end_to_end_start', 'truth')
        if start not in ('truth', 'sensor_error'):
            raise SystemExit(f'end_to_end_start {start!r}: truth or sensor_error')
        if start == 'sensor_error' and config.get('noise_form', 'square') != 'calibrated':
            raise SystemExit('end_to_end_start sensor_error needs noise_form calibrated '
                             '(the start error is the calibrated r0)')
        self.nets.transition.set_normalisation(self.norm.state_mean, self.norm.state_std)
        self.filter_name = config.get('end_to_end_filter', 'denkf')
        if self.filter_name not in END_TO_END_FILTERS:
            raise SystemExit(f'end_to_end_filter {self.filter_name!r}: one of '
                             f'{END_TO_END_FILTERS}')
        self.p = float(config['mask_p'])
        self.sensor_rate_weighting = config.get('sensor_rate_weighting', 'none')
        if self.sensor_rate_weighting not in ('none', 'inverse_mse'):
            raise SystemExit(f'sensor_rate_weighting {self.sensor_rate_weighting!r}: '
                             'none or inverse_mse')
        self.sensor_rate_weight = None
        self.stage, self.step = 0, 0
        self.metrics = {'training_windows': self.train.window_count(),
                        'validation_windows': self.val.window_count()}
        self.seconds = 0.0
        self.init_curves = {}
        if start_ck:
            self.init_from(start_path, start_ck)
        if self.filter_name != 'denkf':
            # The baselines learn their process noise in the loop (the paper's dEKF and
            # dPF-M-lrn).
            self.nets.transition.learn_process_noise()
        self.curves = {name: {'step': [], 'train': [], 'val_step': [], 'val': []}
                       for name in STAGES}
        # The curves of the stages a continuation does not train are those of its start.
        self.curves.update({name: curve for name, curve in self.init_curves.items()
                            if int(config['steps'].get(name, 0)) == 0})
        self.opt = self.make_optimiser()
        # Validation batches drawn once with a seed of their own, not the config's: the same for
        # every run on the same data, so that learning curves compare between runs.
        vrng = np.random.default_rng(VALIDATION_SEED)
        self.val_windows = self.val.windows(vrng, 0, fixed=self.val.fixed_windows(256, length))
        self.val_long_windows = self.val_long.windows(
            vrng, 0, fixed=self.val_long.fixed_windows(48, long))
        self.val_ticks = self.val.ticks_batch(vrng, VALIDATION_TICKS)
        # The free-motion model learns from runs without contact (`free_motion_runs`, default
        # the training runs), split in time as the others.
        g = self.nets.free_motion
        self.free_train, self.val_free_motion = self.train, None
        if g is not None:
            patterns = config.get('free_motion_runs')
            if patterns:
                fm = FreeMotionSamples(resolve_runs(patterns, data_root), self.norm)
                self.free_train, free_val = fm.split(config.get('validation_share', 0.1))
                self.metrics['free_motion_runs'] = len(fm.ticks)
            else:
                free_val = self.val
            self.val_free_motion = free_val.free_motion_batch(vrng, 8192, g.lags_s)

    def build_samples(self, train_runs, val_runs, length, long, w):
        """The training and validation samples of those runs (windows of `length` and `long`
        steps, W = `w`) in the units of `self.norm`."""
        t = window_time(self.config)
        storage = self.obs_storage
        self.train = Samples(train_runs, self.norm, length, self.fixed, w, *t, storage)
        self.train_long = self.train.with_length(long)
        self.val = Samples(val_runs, self.norm, length, self.fixed, w, *t, storage)
        self.val_long = self.val.with_length(long)

    def init_from(self, path: Path, ck: dict):
        """Start from another run's checkpoint `ck` (read from `path`, the config's `init_from`):
        its weights (a sinusoidal-PE sensor converted exactly to one-hot labels when this config
        asks for them), its normalisation and free-motion figures; its compute time counts in
        ours. Every stage this config gives steps then trains on from there."""
        state = ck['nets']
        if (window_time(ck['config']) != window_time(self.config)
                and not self.config['steps'].get('sensor', 0)):
            raise SystemExit(
                f'{path}: its sensor reads windows {window_time(ck["config"])} (spacing_s, '
                f'max_gap_s; None: the last W observations), this config '
                f'{window_time(self.config)}: set obs_window_spacing_s / obs_window_max_gap_s '
                'as the start has them, or train the sensor on the new windows')
        fresh_noise = (ck['config'].get('noise_form', 'square')
                       != self.config.get('noise_form', 'square'))
        optional = ('noise.',) if fresh_noise else ()
        # A free-motion model that gains the per-step std starts that head afresh.
        optional += ('free_motion.s1.', 'free_motion.s_out.', 'free_motion.std_scale')
        if fresh_noise:
            # Another form of the noise model: it starts afresh (its stage fits it).
            state = {k: v for k, v in state.items() if not k.startswith('noise.')}
        if (self.config.get('label_code', 'sinusoidal') == 'one_hot'
                and ck['config'].get('label_code', 'sinusoidal') == 'sinusoidal'):
            state = convert_label_code(state, int(self.config.get('obs_window', 1)))
            before = DenkfNets.from_config(ck['config'])
            before.load_state_dict(ck['nets'])
            self.load_weights(path, state, optional)
            _, y, present, labels, rate, action = self.val_ticks_for_check()
            with torch.no_grad():
                a, _ = before.sensor(y, labels, present, rate, action, None, None)
                b, _ = self.nets.sensor(y, labels, present, rate, action, None, None)
            diff = float((a - b).abs().max())
            print(f'init_from {path}: labels one-hot, sensor output max |diff| {diff:.2e} '
                  'after the conversion')
            if diff > 1e-4:
                raise SystemExit(f'{path}: the label conversion changed the sensor ({diff})')
        self.load_weights(path, state, optional)
        self.norm = Normalisation.from_json(ck['norm'])
        for key in ('free_motion', 'free_motion_runs', 'process_noise_sigma'):
            if key in ck['metrics']:
                self.metrics[key] = ck['metrics'][key]
        self.metrics['init_from'] = {'checkpoint': repo_relative(path),
                                     'config': ck['config']['name'],
                                     'steps': ck['config']['steps'],
                                     'compute_s': round(ck['seconds'], 1)}
        self.seconds = float(ck['seconds'])
        self.init_curves = ck.get('curves', {})

    def load_weights(self, path, state, optional=()):
        """Loads a state dict; only weights under the `optional` prefixes may be missing (they
        keep their initial values)."""
        missing, unexpected = self.nets.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith(tuple(optional)) for k in missing):
            raise SystemExit(f'{path}: checkpoint does not fit the config '
                             f'(missing {missing}, unexpected {unexpected})')

    def val_ticks_for_check(self):
        return self.val.ticks_batch(np.random.default_rng(self.seed + 11), 256)

    def trained_placements(self, runs):
        """Every placement training can draw."""
        from .protocol import trainable_placements
        if self.fixed:
            return [list(self.fixed)]
        out = set()
        for r in runs:
            labels = tuple(int(z) for z in r.labels)
            if len(labels) == 5:
                out.add(labels)
            else:
                out.update(z for z in trainable_placements() if set(z) <= set(labels))
        return [list(z) for z in sorted(out)]

    def stage_lr(self):
        name = STAGES[self.stage] if self.stage < len(STAGES) else 'end_to_end'
        base = self.config['lr'].get(name, 1e-3)
        total = max(1, int(self.config['steps'].get(name, 0)))
        # Cosine decay to 5% of the base rate over the stage.
        return base * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(self.step, total) / total)))

    def make_optimiser(self):
        params = list(self.nets.parameters())
        if STAGES[min(self.stage, len(STAGES) - 1)] == 'end_to_end':
            held = list(self.config.get('end_to_end_frozen', []))
            if self.noise_calibrated():
                # Windows that start at the truth (the default start) lower their loss by
                # distrusting the sensor: r keeps the noise stage's fit (its scale recalibrated
                # after the stage).
                held.append('noise')
            frozen = {id(q) for name in held for q in getattr(self.nets, name).parameters()}
            params = [q for q in params if id(q) not in frozen]
        return torch.optim.AdamW(params, lr=self.stage_lr(), weight_decay=1e-4)

    def noise_calibrated(self):
        return self.nets.noise.form == 'calibrated'

    # -- checkpoints -----------------------------------------------------------------------
    def checkpoint_path(self):
        return self.out_dir / 'checkpoint.pt'

    def modular_checkpoint_path(self):
        return self.out_dir / 'checkpoint-modular.pt'

    def save(self):
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.checkpoint_path().with_suffix('.tmp')
        torch.save({
            'config': self.config, 'nets': self.nets.state_dict(), 'opt': self.opt.state_dict(),
            'stages': list(STAGES), 'stage': self.stage, 'step': self.step,
            'norm': self.norm.to_json(),
            'metrics': self.metrics, 'curves': self.curves, 'seconds': self.seconds,
            'runs': self.run_names, 'trained': self.trained,
            'torch_rng': torch.get_rng_state(), 'np_rng': self.rng.bit_generator.state,
        }, tmp)
        tmp.replace(self.checkpoint_path())

    def load(self, path: Path):
        ck = torch.load(path, weights_only=False)
        if ck.get('stages') != list(STAGES):
            raise SystemExit(f'{path}: written with the stages in another order '
                             f'({ck.get("stages", "before free_motion moved")}); train afresh')
        self.load_weights(path, ck['nets'], optional=('free_motion.',))
        self.stage, self.step = ck['stage'], ck['step']
        self.opt = self.make_optimiser()
        # Mid-stage only: a stage starts with a fresh optimiser (and a checkpoint of fewer
        # stages continues with the new ones).
        if self.stage < len(STAGES) and self.step > 0:
            self.opt.load_state_dict(ck['opt'])
        self.norm = Normalisation.from_json(ck['norm'])
        self.metrics, self.seconds = ck['metrics'], ck['seconds']
        self.curves.update(ck.get('curves', {}))
        torch.set_rng_state(ck['torch_rng'])
        self.rng.bit_generator.state = ck['np_rng']

    # -- stage losses ----------------------------------------------------------------------
    def sensor_loss(self, batch=None):
        c = self.config
        x, y, present, labels, rate, action = batch if batch is not None else \
            self.train.ticks_batch(self.rng, c['batch']['sensor'], c.get('imu_drop_window', 0.15),
                                   c.get('imu_drop', 0.03))
        sensor = self.nets.sensor
        masks = draw_masks(sensor.mask_sizes, x.shape[0], sensor.mask_ps(self.p),
                           ones=batch is not None)
        s, _ = sensor(y, labels, present, rate, action, *masks)
        e2 = self.weighted_sensor_error(s, x)
        if batch is None and self.sensor_rate_weight is not None:
            # Each training tick weighs 1 / (its rate's current mean error): every rate's
            # relative error counts the same (a gradient step on sum over rates of ln MSE_r).
            e2 = e2 * self.sensor_rate_weight.of(rate)
        return torch.mean(e2)

    def weighted_sensor_error(self, s, x):
        """[B] the sensor's squared error per tick, its position rows weighing
        `sensor_position_weight` times the others (the estimate the node is judged by;
        orientation and velocity still shape the features), normalised by the weights' mean."""
        w = torch.ones(s.shape[1])
        w[:3] = float(self.config.get('sensor_position_weight', 1.0))
        return ((s - x) ** 2 * w).sum(dim=1) / w.sum()

    @torch.no_grad()
    def refresh_sensor_rate_weight(self, ticks=8192):
        """With `sensor_rate_weighting: inverse_mse`, the training ticks' weight per rate:
        1 / the deterministic sensor's mean error at that rate on training ticks (no
        augmentation, a seed of its own), scaled to average 1 over the rates."""
        if self.sensor_rate_weighting != 'inverse_mse':
            return
        batch = self.train.ticks_batch(np.random.default_rng(self.seed + 17 + self.step), ticks)
        s, _ = self.deterministic_sensor(batch)
        self.sensor_rate_weight = RateWeight.inverse_mean(
            batch[4][:, 0], self.weighted_sensor_error(s, batch[0]))

    @torch.no_grad()
    def calibrate_process_noise(self, windows=512):
        """sigma = RMS one-step error of the deterministic transition on training windows."""
        t = self.nets.transition
        state, _, _, action, _, rate = self.train.windows(self.rng, windows)
        ones = draw_masks(t.mask_sizes, state.shape[0], self.p, ones=True)
        err = []
        for k in range(action.shape[1]):
            err.append(t(state[:, k], action[:, k], rate, *ones) - state[:, k + 1])
        t.sigma.copy_(torch.cat(err).pow(2).mean(0).sqrt())
        return t.sigma.tolist()

    def transition_loss(self, batch=None):
        stochastic = batch is None
        state, _, _, action, _, rate = batch if batch is not None else self.train.windows(
            self.rng, self.config['batch']['transition'])
        x = state[:, 0]
        loss = 0.0
        t = self.nets.transition
        for k in range(action.shape[1]):
            masks = draw_masks(t.mask_sizes, x.shape[0], t.mask_ps(self.p),
                               ones=not stochastic)
            if stochastic:
                masks[2] = torch.ones_like(masks[2])   # process noise off while fitting f
            x = t(x, action[:, k], rate, *masks)
            loss = loss + torch.mean((x - state[:, k + 1]) ** 2)
        return loss / action.shape[1]

    def noise_loss(self, batch=None):
        c = self.config
        x, y, present, labels, rate, action = batch if batch is not None else \
            self.train.ticks_batch(self.rng, c['batch']['noise'], c.get('imu_drop_window', 0.15),
                                   c.get('imu_drop', 0.03))
        with torch.no_grad():
            sensor = self.nets.sensor
            masks = draw_masks(sensor.mask_sizes, x.shape[0], sensor.mask_ps(self.p))
            s, features = self.nets.sensor(y, labels, present, rate, action, *masks)
        r = self.nets.noise(features)
        return torch.mean(torch.log(r) + (s - x) ** 2 / r)

    @torch.no_grad()
    def deterministic_sensor(self, batch):
        """(the sensor's output [B,O], its features [B,F]) on ticks, all masks ones."""
        x, y, present, labels, rate, action = batch
        sensor = self.nets.sensor
        ones = draw_masks(sensor.mask_sizes, x.shape[0], self.p, ones=True)
        return sensor(y, labels, present, rate, action, *ones)

    def sensor_errors(self, batch):
        """(squared error of the deterministic sensor [B,O], its features [B,F]) on ticks."""
        s, features = self.deterministic_sensor(batch)
        return (s - batch[0]) ** 2, features

    @torch.no_grad()
    def fit_noise_base(self, ticks=8192):
        """r0 = the sensor's per-axis mean squared error on training ticks: the calibrated noise
        model starts as the best constant R."""
        c = self.config
        e2, _ = self.sensor_errors(self.train.ticks_batch(
            self.rng, ticks, c.get('imu_drop_window', 0.15), c.get('imu_drop', 0.03)))
        self.nets.noise.r0.copy_(e2.mean(0))
        return self.nets.noise.r0.tolist()

    @torch.no_grad()
    def calibrate_noise_scale(self, ticks=8192):
        """r0 scaled per axis so that e^2 / r averages 1 on held-out time (the validation split;
        the sensor errs more there than on the ticks it was fitted on). Returns the factors and
        the held-out NLL of r against the best constant R."""
        e2, features = self.sensor_errors(
            self.val.ticks_batch(np.random.default_rng(self.seed + 13), ticks))
        noise = self.nets.noise
        factor = (e2 / noise(features)).mean(0)
        noise.r0.mul_(factor)
        r = noise(features)
        constant = e2.mean(0)
        return {'r0_factor': factor.tolist(), 'r0': noise.r0.tolist(),
                'held_out_nll': float(torch.mean(torch.log(r) + e2 / r)),
                'constant_r_nll': float(torch.mean(torch.log(constant) + e2 / constant))}

    def end_to_end_loss(self, batch=None):
        c = self.config
        if batch is None:
            batch = self.train_long.windows(self.rng, c['batch']['end_to_end'],
                                            c.get('imu_drop_window', 0.15),
                                            c.get('imu_drop', 0.03))
        start = None
        if c.get('end_to_end_start', 'truth') == 'sensor_error':
            start = self.nets.noise.r0.sqrt()
        out = self.filter_window(batch, start_error=start)
        gt = batch[0][:, 1:]
        # The position rows weigh `end_to_end_position_weight` times the others, as in the
        # sensor's stage (equal weights traded the position, what the node is judged by, for
        # the velocity rows: 1000 dEKF steps lowered the loss 25% and raised the sensor's
        # validation position error from 8.20 to 8.75 mm).
        w = torch.ones(gt.shape[-1])
        w[:3] = float(c.get('end_to_end_position_weight', 1.0))
        return sum(torch.mean((out[k] - gt) ** 2 * w) / torch.mean(w)
                   for k in ('xhat', 'f_mean', 's_mean', 'hf_mean'))

    def filter_window(self, batch, start_error=None):
        """The end-to-end stage's filter over a window: the DEnKF or a baseline."""
        c, n = self.config, self.config['ensemble']
        if self.filter_name == 'dekf':
            return ekf_window(self.nets, batch, n, self.p, start_error=start_error)
        if self.filter_name == 'dpf':
            return pf_window(self.nets, batch, n, self.p, c.get('soft_resampling_alpha', 0.5),
                             start_error=start_error)
        return filter_window(self.nets, batch, n, self.p, start_error=start_error)

    def free_motion_loss(self, batch=None):
        """MSE of g; with the per-step std also the Gaussian NLL of the detached residual under
        sigma (which trains the std head only)."""
        g = self.nets.free_motion
        if g is None:
            return None
        commands, position = batch if batch is not None else self.free_train.free_motion_batch(
            self.rng, self.config['batch'].get('free_motion', 512), g.lags_s)
        if not g.per_step_std:
            return torch.mean((g(commands) - position) ** 2)
        mu, sigma = g.position_and_std(commands)
        e = mu - position
        nll = torch.mean(0.5 * (e.detach() / sigma) ** 2 + torch.log(sigma))
        return torch.mean(e ** 2) + FREE_MOTION_NLL_WEIGHT * nll

    @torch.no_grad()
    def calibrate_free_motion(self):
        """residual_std = per-axis RMS error of g on the validation ticks (model units), and its
        position MAE (mm); with the per-step std, std_scale so that e^2 / sigma^2 averages 1 per
        axis on those ticks, and how much sharper than the constant it is (the Gaussian NLL of
        each, per axis, and the share of ticks where sigma is below half the constant)."""
        g = self.nets.free_motion
        commands, position = self.val_free_motion
        if g.per_step_std:
            g.std_scale.fill_(1.0)
            mu, sigma = g.position_and_std(commands)
        else:
            mu, sigma = g(commands), None
        err = mu - position
        g.residual_std.copy_(err.pow(2).mean(0).sqrt())
        std = torch.tensor(self.norm.state_std[:3], dtype=torch.float32)
        out = {'residual_std': g.residual_std.tolist(),
               'position_mae_mm': float((err * std).norm(dim=1).mean() * 1000.0)}
        if sigma is not None:
            g.std_scale.copy_((err / sigma).pow(2).mean(0).sqrt())
            sigma = sigma * g.std_scale
            nll = lambda s: (0.5 * (err / s) ** 2 + torch.log(s)).mean(0)
            out['std_scale'] = g.std_scale.tolist()
            out['nll_per_step_std'] = nll(sigma).tolist()
            out['nll_constant_std'] = nll(g.residual_std.expand_as(err)).tolist()
            out['share_below_half_constant'] = float(
                (sigma < 0.5 * g.residual_std).float().mean())
        return out

    @torch.no_grad()
    def validation_loss(self, name):
        self.nets.eval()
        torch.manual_seed(self.seed + 1)
        batch = {'sensor': self.val_ticks, 'noise': self.val_ticks,
                 'transition': self.val_windows, 'end_to_end': self.val_long_windows,
                 'free_motion': self.val_free_motion}[name]
        loss = {'sensor': self.sensor_loss, 'transition': self.transition_loss,
                'noise': self.noise_loss, 'end_to_end': self.end_to_end_loss,
                'free_motion': self.free_motion_loss}[name](batch)
        self.nets.train()
        return float(loss)

    # -- validation ------------------------------------------------------------------------
    @torch.no_grad()
    def validate(self):
        self.nets.eval()
        state, obs, present, action, labels, rate = self.val_windows
        b, length, _ = obs.shape
        gt = state[:, 1:]
        ones = lambda m, rows: draw_masks(m.mask_sizes, rows, self.p, ones=True)  # noqa: E731
        s, _ = self.nets.sensor(obs.reshape(b * length, -1), labels.repeat_interleave(length, 0),
                                present.reshape(b * length, -1), rate.repeat_interleave(length, 0),
                                action.reshape(b * length, -1),
                                *ones(self.nets.sensor, b * length))
        s = s.reshape(b, length, -1)
        x, rollout = state[:, 0], []
        for k in range(length):
            x = self.nets.transition(x, action[:, k], rate, *ones(self.nets.transition, b))
            rollout.append(x)
        rollout = torch.stack(rollout, 1)
        torch.manual_seed(self.seed + 1)
        out = self.filter_window(self.val_windows)
        long_batch = self.val_long_windows
        long_out = self.filter_window(long_batch)
        long_gt = long_batch[0][:, 1:]
        by_rate = self.sensor_mae_by_rate(self.val_ticks)
        self.nets.train()
        return {
            'validation_windows': b, 'window': length,
            'sensor_position_mae_mm': position_mae_mm(s, gt, self.norm),
            'sensor_orientation_error_rad': orientation_error(s, gt, self.norm),
            'open_loop_position_mae_mm': position_mae_mm(rollout, gt, self.norm),
            'filter_position_mae_mm': position_mae_mm(out['xhat'], gt, self.norm),
            'filter_orientation_error_rad': orientation_error(out['xhat'], gt, self.norm),
            'long_window': long_batch[0].shape[1] - 1,
            'long_filter_position_mae_mm': position_mae_mm(long_out['xhat'], long_gt, self.norm),
            'long_sensor_position_mae_mm': position_mae_mm(long_out['s_mean'], long_gt, self.norm),
            'sensor_position_mae_mm_by_rate': by_rate,
        }

    def sensor_mae_by_rate(self, batch):
        """{rate: the deterministic sensor's position MAE (mm)} on ticks."""
        x, rate = batch[0], batch[4][:, 0]
        s, _ = self.deterministic_sensor(batch)
        return {f'{float(r):g}': round(position_mae_mm(s[rate == r], x[rate == r], self.norm), 3)
                for r in torch.unique(rate)}

    # -- the loop --------------------------------------------------------------------------
    def run(self, checkpoint_every=200):
        losses = {'sensor': self.sensor_loss, 'transition': self.transition_loss,
                  'noise': self.noise_loss, 'end_to_end': self.end_to_end_loss,
                  'free_motion': self.free_motion_loss}
        every = int(self.config.get('validate_every', 100))
        while self.stage < len(STAGES):
            name = STAGES[self.stage]
            # A stage the config gives no steps (or no free-motion model) is skipped.
            total = int(self.config['steps'].get(name, 0))
            if name == 'free_motion' and self.nets.free_motion is None:
                total = 0
            curve = self.curves[name]
            bar = tqdm(total=total, initial=self.step, desc=f'{self.config["name"]} {name}',
                       unit='step', dynamic_ncols=True)
            smoothed = None
            if name == 'noise' and total > 0 and self.step == 0 and self.noise_calibrated():
                self.metrics['noise_r0_initial'] = self.fit_noise_base()
            if name == 'sensor' and self.step < total:
                self.refresh_sensor_rate_weight()
            while self.step < total:
                t = time.perf_counter()
                for group in self.opt.param_groups:
                    group['lr'] = self.stage_lr()
                loss = losses[name]()
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.nets.parameters(), 10.0)
                self.opt.step()
                self.step += 1
                self.seconds += time.perf_counter() - t
                value = float(loss.detach())
                smoothed = value if smoothed is None else 0.95 * smoothed + 0.05 * value
                bar.update(1)
                if self.step % 20 == 0:
                    curve['step'].append(self.step)
                    curve['train'].append(smoothed)
                    bar.set_postfix(loss=f'{smoothed:.4f}')
                if self.step % every == 0 or self.step == total:
                    curve['val_step'].append(self.step)
                    curve['val'].append(self.validation_loss(name))
                    if name == 'sensor' and self.step < total:
                        self.refresh_sensor_rate_weight()
                if self.step % checkpoint_every == 0:
                    self.save()
            bar.close()
            if name == 'transition' and (total > 0 or 'process_noise_sigma' not in self.metrics):
                self.metrics['process_noise_sigma'] = self.calibrate_process_noise()
            if name in ('noise', 'end_to_end') and self.noise_calibrated():
                self.metrics[f'noise_scale_after_{name}'] = self.calibrate_noise_scale()
                tqdm.write(f'{name}: r calibrated on held-out time: '
                           f'{json.dumps(self.metrics[f"noise_scale_after_{name}"])}')
            if name == 'free_motion':
                if total > 0:
                    self.metrics['free_motion'] = self.calibrate_free_motion()
                    tqdm.write(f'free_motion: {json.dumps(self.metrics["free_motion"])}')
                self.stage += 1
                self.step = 0
                self.opt = self.make_optimiser()
                self.save()
                shutil.copyfile(self.checkpoint_path(), self.modular_checkpoint_path())
                continue
            self.metrics[f'after_{name}'] = self.validate()
            if name == 'sensor' and self.sensor_rate_weight is not None:
                self.metrics['sensor_rate_weight'] = self.sensor_rate_weight.to_json()
            tqdm.write(f'{name}: {json.dumps(self.metrics[f"after_{name}"])}')
            self.stage += 1
            self.step = 0
            self.opt = self.make_optimiser()
            self.save()
        return self.metrics


def repo_relative(path: Path) -> str:
    """The path relative to the repository when it lies inside it (manifests name no local
    directories), else as given."""
    root = Path(__file__).resolve().parents[2]
    # As written first (a directory of the repository may be a link to another disk), then with
    # the links resolved.
    for candidate in (Path(path).absolute(), Path(path).resolve()):
        try:
            return str(candidate.relative_to(root))
        except ValueError:
            pass
    return str(path)


def init_checkpoint(config, out_root: Path) -> Path:
    """The checkpoint a config's `init_from` names: `{config, checkpoint}` of a run under the
    same output root."""
    init = config['init_from']
    if 'model' in init:
        model = Path(init['model'])
        model = model if model.is_absolute() else Path(__file__).resolve().parents[2] / model
        path = out_root / f'from-{model.name}' / 'checkpoint.pt'
        # Rebuilt when missing or older than the model's files (a model exported since).
        newest = max(f.stat().st_mtime for f in model.iterdir())
        if not path.is_file() or path.stat().st_mtime < newest:
            from .from_model import checkpoint_from_model
            checkpoint_from_model(model, path)
        return path
    return out_root / init['config'] / init.get('checkpoint', 'checkpoint-modular.pt')


def train(config_path: Path, data_root: Path, out_root: Path, resume: bool, threads: int):
    torch.set_num_threads(threads)
    config = json.loads(Path(config_path).read_text())
    if config.get('init_from') and not init_checkpoint(config, out_root).is_file():
        # The run this one continues from is trained first (its config beside this one).
        base = Path(config_path).with_name(f'{config["init_from"]["config"]}.json')
        print(f'{config["name"]} starts from {base.stem}: training it first')
        train(base, data_root, out_root, resume, threads)
    out_dir = out_root / config['name']
    trainer = Trainer(config, data_root, out_dir)
    if resume and trainer.checkpoint_path().is_file():
        trainer.load(trainer.checkpoint_path())
        print(f'resumed {trainer.checkpoint_path()} at stage {trainer.stage} step {trainer.step}')
    print(f'{config["name"]}: {trainer.train.window_count()} training windows from '
          f'{len(trainer.run_names)} runs, {trainer.val.window_count()} validation windows')
    trainer.run()
    print(f'{config["name"]}: trained in {trainer.seconds:.0f} s of compute; '
          f'checkpoint {trainer.checkpoint_path()}')
    from .curves import plot_curves
    plot_curves(trainer.curves, out_dir / 'learning_curves.png', config['name'])
    return trainer
