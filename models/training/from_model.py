"""A training checkpoint rebuilt from an exported model directory (its ONNX files and manifest),
so that a run can start from the shipped modules without the checkpoint they were exported
from (`init_from: {"model": "models/denkf-pe-te"}` in a config).

The weights are the graphs' initializers, by name (torch's export keeps the parameter names;
a Linear layer whose product became a MatMul keeps its weight transposed under an `onnx::`
name, matched by shape). The normalisation, trained rates and placements, metrics and curves
come from the manifest, the architecture from the config of the manifest's name. The result is
checked as an export is: every module in torch against the directory's graphs in ONNX Runtime.
"""
import json
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from .data import Normalisation
from .export import parity
from .nets import DenkfNets

CONFIGS = Path(__file__).resolve().parent / 'configs'
# Module name in the state dict -> graph file; the sensor is exported wrapped (`module.`).
GRAPHS = {'transition': ('transition.onnx', ''), 'sensor': ('sensor.onnx', 'module.'),
          'observation': ('observation.onnx', ''), 'noise': ('noise.onnx', ''),
          'free_motion': ('free_motion.onnx', '')}


def module_state(nets, name, graph_path: Path, prefix: str, manifest_values):
    """The state dict entries of `nets.<name>` from the graph's initializers (and a buffer
    the graph does not use from `manifest_values`, by key without the module prefix)."""
    graph = onnx.load(str(graph_path)).graph
    found = {i.name: numpy_helper.to_array(i).copy() for i in graph.initializer}
    found.update({prefix + k: np.asarray(v, dtype=np.float32) for k, v in manifest_values.items()})
    module = getattr(nets, name)
    out, unnamed = {}, {k: v for k, v in found.items() if k.startswith('onnx::')}
    for key, value in module.state_dict().items():
        array = found.get(prefix + key)
        if array is None and value.dim() == 2:
            # A MatMul's weight, transposed, under a generated name: the one of that shape.
            fits = [k for k, v in unnamed.items() if v.shape == tuple(value.shape[::-1])]
            if len(fits) != 1:
                raise SystemExit(f'{graph_path}: {key} [{tuple(value.shape)}] is not one '
                                 f'initializer of the graph ({len(fits)} fit)')
            array = unnamed.pop(fits[0]).T
        if array is None:
            raise SystemExit(f'{graph_path}: no initializer for {key}')
        if tuple(array.shape) != tuple(value.shape):
            raise SystemExit(f'{graph_path}: {key} is {array.shape}, the config makes it '
                             f'{tuple(value.shape)}')
        out[f'{name}.{key}'] = torch.from_numpy(np.ascontiguousarray(array)).to(value.dtype)
    return out


def checkpoint_from_model(model_dir: Path, out_path: Path) -> Path:
    """Writes a checkpoint (the trainer's format, at the end of its stages) of the model in
    `model_dir` to `out_path`; returns it."""
    manifest = json.loads((model_dir / 'manifest.json').read_text())
    # A model made from others' weights (models/tools/average_sensor.py) names the config
    # that has its architecture; a trained one is its config's name.
    architecture = manifest['training']['metrics'].get('architecture_config', manifest['name'])
    config_path = CONFIGS / f'{architecture}.json'
    if not config_path.is_file():
        raise SystemExit(f'{model_dir}: no training config {config_path} for its architecture')
    config = json.loads(config_path.read_text())
    # The sensor's window as the model has it (a config may have changed since the export).
    for key in ('obs_window_spacing_s', 'obs_window_max_gap_s'):
        config.pop(key, None)
    timing = manifest['dims'].get('obs_window_time')
    if timing:
        config['obs_window_spacing_s'] = timing['spacing_s']
        config['obs_window_max_gap_s'] = timing['max_gap_s']
    nets = DenkfNets.from_config(config)
    state = {}
    for name, (file, prefix) in GRAPHS.items():
        if getattr(nets, name, None) is None:
            continue
        # g's residual std is the contact score's unit, read by the node from the manifest.
        values = ({'residual_std': manifest['free_motion']['residual_std']}
                  if name == 'free_motion' else {})
        state.update(module_state(nets, name, model_dir / file, prefix, values))
    nets.load_state_dict(state)
    nets.eval()
    worst = parity(nets, model_dir, float(config['mask_p']))
    norm = Normalisation.from_manifest(manifest['normalisation'])
    metrics = dict(manifest['training']['metrics'])
    curves = metrics.pop('learning_curves', {})
    stages = metrics.get('stages_trained', [])
    out_path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({
        'config': config, 'nets': nets.state_dict(), 'opt': {}, 'stages': stages,
        'stage': len(stages), 'step': 0, 'norm': norm.to_json(), 'metrics': metrics,
        'curves': curves, 'seconds': float(metrics.get('training_compute_s', 0.0)),
        'runs': metrics.get('runs', []), 'trained': manifest['trained'],
    }, out_path)
    print(f'{model_dir}: rebuilt as {out_path}; torch vs its ONNX graphs max |diff| {worst:.2e}')
    return out_path
