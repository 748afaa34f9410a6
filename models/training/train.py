"""Training of one model: staged pre-training of the modules, then end-to-end training through
the differentiable filter with the paper's intermediate losses.

Stages, in order (each resumable from the checkpoint):
  sensor       s(y, Z) -> x, MSE, with random IMU drop-outs (missing modalities)
  transition   open-loop rollouts of f over windows from the true x_0, MSE at every step
  noise        r(features) as the variance of the sensor's error (Gaussian NLL)
  end_to_end   the DEnKF over windows: MSE(xhat) + MSE(mean f) + MSE(mean s) + MSE(mean h(f))
All in normalised units, AdamW. One seed makes a run reproducible (CPU, fixed thread count).
"""
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .data import Normalisation, Windows, load_runs, split_run
from .enkf import filter_window
from .nets import DenkfNets, draw_masks

STAGES = ('sensor', 'transition', 'noise', 'end_to_end')


def resolve_runs(patterns, root: Path):
    dirs = []
    for pattern in patterns:
        found = sorted(p for p in root.glob(pattern) if (p / 'meta.json').is_file())
        if not found:
            raise SystemExit(f'no extracted run matches {root / pattern} '
                             '(run `python -m models.training prepare` first)')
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
        dirs = resolve_runs(config['train_runs'], data_root)
        runs = load_runs(dirs)
        self.run_names = [d.name for d in dirs]
        self.trained = {
            'rates_hz': sorted({r.rate_hz for r in runs}, reverse=True),
            'imu_labels': sorted({tuple(int(v) for v in r.labels) for r in runs}),
        }
        split = [split_run(r, config.get('validation_share', 0.1)) for r in runs]
        self.train_runs = [t for t, _ in split]
        self.val_runs = [v for _, v in split]
        self.norm = Normalisation.fit(self.train_runs)
        length = int(config['window'])
        self.train = Windows(self.train_runs, self.norm, length)
        self.val = Windows(self.val_runs, self.norm, length, stride=length)
        long = int(config.get('end_to_end_window', length))
        self.train_long = Windows(self.train_runs, self.norm, long)
        self.val_long = Windows(self.val_runs, self.norm, long, stride=long)
        self.nets = DenkfNets(use_pe=config['use_pe'], use_te=config['use_te'],
                              sensor_hidden=config.get('sensor_hidden', (256, 512, 256)),
                              features=config.get('features', 64))
        self.p = float(config['mask_p'])
        self.stage, self.step = 0, 0
        self.metrics = {'training_windows': len(self.train), 'validation_windows': len(self.val)}
        self.seconds = 0.0
        self.opt = self.make_optimiser()

    def make_optimiser(self):
        lr = self.config['lr'][STAGES[self.stage]] if self.stage < len(STAGES) else 1e-4
        return torch.optim.AdamW(self.nets.parameters(), lr=lr, weight_decay=1e-4)

    # -- checkpoints -----------------------------------------------------------------------
    def checkpoint_path(self):
        return self.out_dir / 'checkpoint.pt'

    def save(self):
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.checkpoint_path().with_suffix('.tmp')
        torch.save({
            'config': self.config, 'nets': self.nets.state_dict(), 'opt': self.opt.state_dict(),
            'stage': self.stage, 'step': self.step, 'norm': self.norm.to_json(),
            'metrics': self.metrics, 'seconds': self.seconds, 'runs': self.run_names,
            'trained': self.trained,
            'torch_rng': torch.get_rng_state(), 'np_rng': self.rng.bit_generator.state,
        }, tmp)
        tmp.replace(self.checkpoint_path())

    def load(self, path: Path):
        ck = torch.load(path, weights_only=False)
        self.nets.load_state_dict(ck['nets'])
        self.stage, self.step = ck['stage'], ck['step']
        self.opt = self.make_optimiser()
        if self.stage < len(STAGES):
            self.opt.load_state_dict(ck['opt'])
        self.norm = Normalisation.from_json(ck['norm'])
        self.metrics, self.seconds = ck['metrics'], ck['seconds']
        torch.set_rng_state(ck['torch_rng'])
        self.rng.bit_generator.state = ck['np_rng']

    # -- batches ---------------------------------------------------------------------------
    def window_batch(self, size, windows=None):
        w = self.train if windows is None else windows
        idx = torch.from_numpy(self.rng.integers(0, len(w), size))
        return w.batch(idx)

    def tick_batch(self, size):
        """Single ticks: (x [B,S], y [B,30], present [B,5], labels [B,5])."""
        state, obs, present, _, labels, _ = self.window_batch(size)
        k = torch.from_numpy(self.rng.integers(0, obs.shape[1], size))
        rows = torch.arange(size)
        return state[rows, k + 1], obs[rows, k], present[rows, k], labels

    # -- stage losses ----------------------------------------------------------------------
    def sensor_loss(self):
        c = self.config
        x, y, present, labels = self.tick_batch(c['batch']['sensor'])
        drop = torch.from_numpy(self.rng.random(present.shape) < c.get('imu_drop', 0.05))
        present = present * (~drop).float()
        masks = draw_masks(self.nets.sensor.mask_sizes, x.shape[0], self.p)
        s, _ = self.nets.sensor(y, labels, present, *masks)
        return torch.mean((s - x) ** 2)

    @torch.no_grad()
    def calibrate_process_noise(self, windows=64):
        """sigma = RMS one-step error of the deterministic transition on training windows."""
        t = self.nets.transition
        state, _, _, action, _, rate = self.window_batch(windows * 8)
        ones = draw_masks(t.mask_sizes, state.shape[0], self.p, ones=True)
        err = []
        for k in range(action.shape[1]):
            err.append(t(state[:, k], action[:, k], rate, *ones) - state[:, k + 1])
        t.sigma.copy_(torch.cat(err).pow(2).mean(0).sqrt())
        return t.sigma.tolist()

    def transition_loss(self):
        state, _, _, action, _, rate = self.window_batch(self.config['batch']['transition'])
        x = state[:, 0]
        loss = 0.0
        t = self.nets.transition
        for k in range(action.shape[1]):
            masks = draw_masks(t.mask_sizes, x.shape[0], t.mask_ps(self.p))
            x = t(x, action[:, k], rate, *masks)
            loss = loss + torch.mean((x - state[:, k + 1]) ** 2)
        return loss / action.shape[1]

    def noise_loss(self):
        x, y, present, labels = self.tick_batch(self.config['batch']['noise'])
        with torch.no_grad():
            masks = draw_masks(self.nets.sensor.mask_sizes, x.shape[0], self.p)
            s, features = self.nets.sensor(y, labels, present, *masks)
        r = self.nets.noise(features)
        return torch.mean(torch.log(r) + (s - x) ** 2 / r)

    def end_to_end_loss(self):
        c = self.config
        batch = self.window_batch(c['batch']['end_to_end'], self.train_long)
        out = filter_window(self.nets, batch, c['ensemble'], self.p)
        gt = batch[0][:, 1:]
        return sum(torch.mean((out[k] - gt) ** 2) for k in ('xhat', 'f_mean', 's_mean', 'hf_mean'))

    # -- validation ------------------------------------------------------------------------
    @torch.no_grad()
    def validate(self):
        self.nets.eval()
        v = self.val
        n = min(len(v), 256)
        idx = torch.arange(n)
        state, obs, present, action, labels, rate = v.batch(idx)
        b, length, _ = obs.shape
        gt = state[:, 1:]
        ones = lambda m, rows: draw_masks(m.mask_sizes, rows, self.p, ones=True)  # noqa: E731
        s, _ = self.nets.sensor(obs.reshape(b * length, -1), labels.repeat_interleave(length, 0),
                                present.reshape(b * length, -1), *ones(self.nets.sensor, b * length))
        s = s.reshape(b, length, -1)
        x, rollout = state[:, 0], []
        for k in range(length):
            x = self.nets.transition(x, action[:, k], rate, *ones(self.nets.transition, b))
            rollout.append(x)
        rollout = torch.stack(rollout, 1)
        torch.manual_seed(self.seed + 1)
        out = filter_window(self.nets, (state, obs, present, action, labels, rate),
                            self.config['ensemble'], self.p)
        lv = self.val_long
        long_batch = lv.batch(torch.arange(min(len(lv), 64)))
        long_out = filter_window(self.nets, long_batch, self.config['ensemble'], self.p)
        long_gt = long_batch[0][:, 1:]
        self.nets.train()
        return {
            'validation_windows': n, 'window': length,
            'sensor_position_mae_mm': position_mae_mm(s, gt, self.norm),
            'sensor_orientation_error_rad': orientation_error(s, gt, self.norm),
            'open_loop_position_mae_mm': position_mae_mm(rollout, gt, self.norm),
            'filter_position_mae_mm': position_mae_mm(out['xhat'], gt, self.norm),
            'filter_orientation_error_rad': orientation_error(out['xhat'], gt, self.norm),
            'long_window': lv.length,
            'long_filter_position_mae_mm': position_mae_mm(long_out['xhat'], long_gt, self.norm),
            'long_sensor_position_mae_mm': position_mae_mm(long_out['s_mean'], long_gt, self.norm),
        }

    # -- the loop --------------------------------------------------------------------------
    def run(self, checkpoint_every=200):
        losses = {'sensor': self.sensor_loss, 'transition': self.transition_loss,
                  'noise': self.noise_loss, 'end_to_end': self.end_to_end_loss}
        while self.stage < len(STAGES):
            name = STAGES[self.stage]
            total = int(self.config['steps'][name])
            bar = tqdm(total=total, initial=self.step, desc=f'{self.config["name"]} {name}',
                       unit='step', dynamic_ncols=True)
            while self.step < total:
                t = time.perf_counter()
                loss = losses[name]()
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.nets.parameters(), 10.0)
                self.opt.step()
                self.step += 1
                self.seconds += time.perf_counter() - t
                bar.update(1)
                if self.step % 20 == 0:
                    bar.set_postfix(loss=f'{loss.item():.4f}')
                if self.step % checkpoint_every == 0:
                    self.save()
            bar.close()
            if name == 'transition':
                self.metrics['process_noise_sigma'] = self.calibrate_process_noise()
            self.metrics[f'after_{name}'] = self.validate()
            tqdm.write(f'{name}: {json.dumps(self.metrics[f"after_{name}"])}')
            self.stage += 1
            self.step = 0
            self.opt = self.make_optimiser()
            self.save()
        return self.metrics


def train(config_path: Path, data_root: Path, out_root: Path, resume: bool, threads: int):
    torch.set_num_threads(threads)
    config = json.loads(Path(config_path).read_text())
    out_dir = out_root / config['name']
    trainer = Trainer(config, data_root, out_dir)
    if resume and trainer.checkpoint_path().is_file():
        trainer.load(trainer.checkpoint_path())
        print(f'resumed {trainer.checkpoint_path()} at stage {trainer.stage} step {trainer.step}')
    print(f'{config["name"]}: {len(trainer.train)} training windows from '
          f'{len(trainer.train_runs)} runs, {len(trainer.val)} validation windows')
    trainer.run()
    print(f'{config["name"]}: trained in {trainer.seconds:.0f} s of compute; '
          f'checkpoint {trainer.checkpoint_path()}')
    return trainer
