"""Export of a trained checkpoint to the node's ONNX contract (models/README.md): one file per
module (float32, batch axis E dynamic, masks as inputs, opset 17) and manifest.json with the
dims, tensors, masks, normalisation, units, embeddings, trained rates and placements, and the
provenance (data, seed, steps, validation metrics). Then the parity check: each exported file
in ONNX Runtime against torch on the same inputs and masks.
"""
import copy
import json
import math
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from .data import Normalisation, window_time
from .nets import (DenkfNets, Unmasked, PE_POSITIONS, TE_D_MODEL, TE_HARMONICS, TE_RATE_HIGH_HZ,
                   TE_RATE_LOW_HZ, draw_masks)

OPSET = 17
PARITY_TOLERANCE = 1e-5


def load_checkpoint(path: Path):
    ck = torch.load(path, weights_only=False)
    c = ck['config']
    nets = DenkfNets.from_config(c)
    nets.load_state_dict(ck['nets'])
    nets.eval()
    return ck, nets


def module_specs(nets: DenkfNets, p: float):
    """(module name, torch module, [(input, width)], [(output, width)], [(mask, size)])."""
    t, s = nets.transition, nets.sensor
    f = s.l3.out_features
    # A sensor trained without dropout is exported without mask inputs.
    sensor_masks = [(f'mask_{i}', m, q) for i, (m, q) in enumerate(zip(s.mask_sizes, s.mask_ps(p)))]
    sensor = s
    if all(q == 0.0 for _, _, q in sensor_masks):
        sensor, sensor_masks = Unmasked(s, len(sensor_masks)), []
    n = nets.state_dim
    return [
        ('transition', t, [('state', n), ('action', 40), ('rate_hz', 1)], [('state_next', n)],
         [(f'mask_{i}', m, q) for i, (m, q) in enumerate(zip(t.mask_sizes, t.mask_ps(p)))]),
        ('sensor', sensor, [('obs', 30 * s.window), ('imu_location', 5),
                            ('imu_present', 5 * s.window), ('rate_hz', 1),
                            ('action', s.action_dim)],
         [('obs_latent', n), ('features', f)], sensor_masks),
        ('observation', nets.observation, [('state', n)], [('obs_pred', n)], []),
        ('noise', nets.noise, [('features', f)], [('r_diag', n)], []),
    ] + ([('free_motion', nets.free_motion,
           [('commands', len(nets.free_motion.lags_s) * 40)],
           [('position', 3)] + ([('position_std', 3)] if nets.free_motion.per_step_std else []),
           [])]
         if nets.free_motion is not None else [])


def example_inputs(name, inputs, masks, e, p, rng):
    """Plausible inputs for tracing and the parity check."""
    xs = []
    for n, w in inputs:
        if n == 'imu_location':
            xs.append(torch.tensor(rng.integers(1, 21, (e, w)), dtype=torch.float32))
        elif n == 'imu_present':
            xs.append(torch.tensor(rng.random((e, w)) > 0.2, dtype=torch.float32))
        elif n == 'rate_hz':
            xs.append(torch.tensor(rng.uniform(4.0, 60.0, (e, 1)), dtype=torch.float32))
        elif n == 'features':
            xs.append(torch.tensor(np.abs(rng.standard_normal((e, w))), dtype=torch.float32))
        else:
            xs.append(torch.tensor(rng.standard_normal((e, w)), dtype=torch.float32))
    gen = torch.Generator().manual_seed(int(rng.integers(1 << 30)))
    xs += draw_masks([m for _, m, _ in masks], e, [q for _, _, q in masks], generator=gen)
    return xs


def window_time_dims(config):
    """The manifest's `dims.obs_window_time` for a config whose window is fixed in time."""
    spacing, max_gap = window_time(config)
    return {} if spacing is None else {
        'obs_window_time': {'spacing_s': spacing, 'max_gap_s': max_gap}}


def export(checkpoint: Path, out_dir: Path, data_note: str = None):
    ck, nets = load_checkpoint(checkpoint)
    c = ck['config']
    p = float(c['mask_p'])
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    modules = {}
    for name, module, inputs, outputs, masks in module_specs(nets, p):
        names_in = [n for n, _ in inputs] + [n for n, _, _ in masks]
        names_out = [n for n, _ in outputs]
        args = tuple(example_inputs(name, inputs, masks, 4, p, rng))
        path = out_dir / f'{name}.onnx'
        torch.onnx.export(module, args, str(path), input_names=names_in, output_names=names_out,
                          dynamic_axes={n: {0: 'E'} for n in names_in + names_out},
                          opset_version=OPSET, dynamo=False, do_constant_folding=True)
        spec = {
            'file': path.name,
            'inputs': [{'name': n, 'shape': ['E', w]} for n, w in inputs]
            + [{'name': n, 'shape': ['E', w]} for n, w, _ in masks],
            'outputs': [{'name': n, 'shape': ['E', w]} for n, w in outputs],
            'masks': [{'name': n, 'size': m, 'p': q} for n, m, q in masks],
        }
        if name == 'free_motion':
            g = nets.free_motion
            free_motion = {
                'module': spec,
                'lags_s': list(g.lags_s),
                'residual_std': g.residual_std.tolist(),
                'calibration': ('RMS position error per axis (model units) on the validation '
                                f'ticks of the training runs: '
                                f'{ck["metrics"]["free_motion"]["position_mae_mm"]:.1f} mm MAE'
                                + ('; position_std: its per-step error std, rescaled so that '
                                   'e^2 / std^2 averages 1 per axis on those ticks'
                                   if g.per_step_std else '')),
            }
        else:
            modules[name] = spec
    norm = Normalisation.from_json(ck['norm'])
    runs = ck['runs']
    metrics = dict(ck['metrics'])
    metrics['steps'] = c['steps']
    # The stages this checkpoint went through (a modular snapshot stops before end_to_end).
    metrics['stages_trained'] = list(ck.get('stages', []))[: ck['stage']]
    metrics['training_compute_s'] = round(ck['seconds'], 1)
    metrics['positional_embedding'] = bool(c['use_pe'])
    metrics['label_code'] = c.get('label_code', 'sinusoidal')
    metrics['noise_form'] = c.get('noise_form', 'square')
    metrics['temporal_embedding'] = bool(c['use_te'])
    metrics['runs'] = runs
    metrics['learning_curves'] = ck.get('curves', {})
    metrics['velocity_state'] = nets.state_dim > 7
    e2e_done = 'end_to_end' in metrics['stages_trained']
    e2e_samples = c['steps']['end_to_end'] * c['batch']['end_to_end'] if e2e_done else 0
    windows = max(1, int(metrics.get('training_windows', 1)))
    manifest = {
        'format_version': 1,
        'name': c['name'],
        'description': c['description'],
        'dims': {'state': nets.state_dim, 'obs_raw': 30, 'imu_slots': 5,
                 'obs_latent': nets.state_dim, 'action': 40,
                 'features': nets.sensor.l3.out_features,
                 **({'obs_window': nets.sensor.window} if nets.sensor.window > 1 else {}),
                 **window_time_dims(c)},
        'modules': modules,
        'normalisation': norm.to_manifest(),
        'units': {'state': ['m', 'm', 'm', '1', '1', '1', '1']
                  + ['m/s'] * (nets.state_dim - 7),
                  'obs': ['m/s^2'] * 3 + ['rad/s'] * 3 + ['m/s^2'] * 3 + ['rad/s'] * 3
                  + ['m/s^2'] * 3 + ['rad/s'] * 3 + ['m/s^2'] * 3 + ['rad/s'] * 3
                  + ['m/s^2'] * 3 + ['rad/s'] * 3,
                  'action': [c.get('action_unit', 'kPa')] * 40},
        'embeddings': {
            'positional': {'d_model': nets.sensor.pe_table.shape[1], 'positions': PE_POSITIONS,
                           'code': c.get('label_code', 'sinusoidal'), 'combine': 'concat'},
            'temporal': {'d_model': TE_D_MODEL,
                         'rates_hz': [TE_RATE_HIGH_HZ, TE_RATE_LOW_HZ],
                         'lookup': 'continuous', 'harmonics': TE_HARMONICS},
        },
        'trained': {'rates_hz': ck['trained']['rates_hz'],
                    'imu_labels': [list(z) for z in ck['trained']['imu_labels']]},
        'training': {
            'data': data_note or c['data'],
            'seed': int(c['seed']),
            'epochs': max(1, math.ceil(e2e_samples / windows)),
            'metrics': metrics,
            # The filter the end-to-end stage trained through (the node's estimator name).
            **({'trained_through': c.get('end_to_end_filter', 'denkf')}
               if e2e_samples > 0 else {}),
        },
        **({'free_motion': free_motion} if nets.free_motion is not None else {}),
        'checks': {'jacobians': jacobian_check(nets, norm)},
    }
    (out_dir / 'manifest.json').write_text(json.dumps(manifest, indent=2) + '\n')
    curves = Path(checkpoint).parent / 'learning_curves.png'
    if curves.is_file():
        shutil.copyfile(curves, out_dir / curves.name)
    worst = parity(nets, out_dir, p)
    print(f'exported {c["name"]} to {out_dir}; torch vs ONNX Runtime max |diff| {worst:.2e}')
    return worst


JACOBIAN_CHECK_RATE_HZ = 30.0
# The node's central-difference step (src/filter/ekf.rs JACOBIAN_STEP), model units.
JACOBIAN_STEP = 1e-3


@torch.no_grad()
def central_difference(fn, x0, step):
    """[O, S] central differences of fn ([1, S] -> [1, O]) at x0 with the given step."""
    columns = []
    for i in range(x0.shape[1]):
        d = torch.zeros_like(x0)
        d[0, i] = step
        columns.append((fn(x0 + d) - fn(x0 - d))[0] / (2.0 * step))
    return torch.stack(columns, dim=1)


def jacobian_check(nets: DenkfNets, norm: Normalisation, tries=64):
    """torch's autograd Jacobians of the deterministic transition (at the action mean, 30 Hz)
    and observation modules, for the node's central differences to be checked against (the
    dEKF's F and H). The point is the state mean, or the first of a fixed sequence of points
    near it where the modules are smooth within the node's step (leaky-ReLU units change slope
    at zero: where one's pre-activation lies within the step, the central difference is the
    secant across the kink, 0.018 off autograd for the shipped transition at the mean, and the
    two would not measure the same thing)."""
    nets = copy.deepcopy(nets).double()                # the caller's modules stay float32
    t, observation = nets.transition, nets.observation
    n = nets.state_dim
    a0 = torch.zeros(1, 40, dtype=torch.float64)       # the action mean, normalised
    rate = torch.tensor([[JACOBIAN_CHECK_RATE_HZ]], dtype=torch.float64)
    ones = [m.double() for m in draw_masks(t.mask_sizes, 1, 0.5, ones=True)]
    fns = (lambda x: t(x, a0, rate, *ones), observation)
    directions = torch.randn(tries, 1, n, generator=torch.Generator().manual_seed(5),
                             dtype=torch.float64)
    for k in range(tries):
        x0 = 0.05 * k * directions[k]                    # model units: k = 0 is the mean
        jac = [torch.autograd.functional.jacobian(lambda x: fn(x)[0], x0)[:, 0, :]
               for fn in fns]
        gap = max(float((central_difference(fn, x0, JACOBIAN_STEP) - j.detach()).abs().max())
                  for fn, j in zip(fns, jac))
        if gap < 1e-6:
            break
    else:
        raise SystemExit(f'jacobian check: no point of {tries} where the modules are smooth '
                         f'within the step {JACOBIAN_STEP}')
    return {
        'state': x0[0].tolist(),
        'action': [float(v) for v in norm.action_mean],
        'rate_hz': JACOBIAN_CHECK_RATE_HZ,
        'transition': jac[0].tolist(),
        'observation': jac[1].tolist(),
        'note': (f'torch autograd (float64) at this state (model units; point {k} of the '
                 f'sequence, 0 the state mean, the first where the modules are smooth within '
                 f'the step {JACOBIAN_STEP}) and the action mean (physical units), '
                 f'deterministic modules; rows: outputs, columns: state'),
    }


def parity(nets: DenkfNets, out_dir: Path, p: float, e: int = 32, seed: int = 11):
    """Largest |torch - onnxruntime| over every module's outputs, same inputs and masks."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    for name, module, inputs, outputs, masks in module_specs(nets, p):
        args = example_inputs(name, inputs, masks, e, p, rng)
        with torch.no_grad():
            ref = module(*args)
        ref = ref if isinstance(ref, tuple) else (ref,)
        session = ort.InferenceSession(str(out_dir / f'{name}.onnx'), options,
                                       providers=['CPUExecutionProvider'])
        names = [n for n, _ in inputs] + [n for n, _, _ in masks]
        feed = {n: a.numpy() for n, a in zip(names, args)}
        got = session.run([n for n, _ in outputs], feed)
        for r, g in zip(ref, got):
            worst = max(worst, float(np.max(np.abs(r.numpy() - g))))
    if worst > PARITY_TOLERANCE:
        raise SystemExit(f'parity check failed: torch vs ONNX Runtime differ by {worst:.2e} '
                         f'(> {PARITY_TOLERANCE})')
    return worst
