#!/usr/bin/env python3
"""A model whose sensor is the mean of the sensor weights of models of one lineage (weight
averaging): every other module, the normalisation and the metrics come from the last model.

Models trained one from another (`init_from: {model}`, the sensor trained further in each)
stay close in weight space, and the mean of their weights is often nearer the centre of the
loss basin than any one of them. This writes a training checkpoint of that mean (the trainer's
format, rebuilt from each directory's ONNX graphs by `from_model.py`) and exports it as
`export` does, with the parity check:

    .venv/bin/python models/tools/average_sensor.py models/denkf-pe-te-timed-more-runs-4 \
        models/denkf-pe-te-timed-more-runs-5 --name soup-4-5 --out out/candidates/soup-4-5

The result is a candidate like any trained one: calibrate it (`calibrate --model DIR`) and
compare it on the calibration side (`models/tools/accuracy_by_rate.py`) before it meets the
test bags.
"""
import argparse
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from models.training.export import export  # noqa: E402
from models.training.from_model import checkpoint_from_model  # noqa: E402


def averaged_checkpoint(models, name: str, out_path: Path) -> Path:
    """Writes the checkpoint of the last of `models` with its `sensor.*` weights replaced by
    their mean over all of them; returns it."""
    with tempfile.TemporaryDirectory() as tmp:
        points = [torch.load(checkpoint_from_model(m, Path(tmp) / f'{i}.pt'), weights_only=False)
                  for i, m in enumerate(models)]
    base = points[-1]
    for other, model in zip(points[:-1], models[:-1]):
        if other['norm'] != base['norm'] or other['nets'].keys() != base['nets'].keys():
            raise SystemExit(f'{model}: not the same normalisation and modules as {models[-1]}')
    keys = [k for k in base['nets'] if k.startswith('sensor.')]
    for k in keys:
        base['nets'][k] = torch.stack([p['nets'][k].float() for p in points]).mean(0).to(
            base['nets'][k].dtype)
    names = ', '.join(str(m) for m in models)
    base['metrics'] = dict(base['metrics'], sensor_weights_averaged_over=[str(m) for m in models],
                           architecture_config=base['config']['name'])
    base['config'] = dict(base['config'], name=name, description=(
        f'The sensor weights averaged over {names}; every other module from {models[-1]}.'))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(base, out_path)
    print(f'{out_path}: {len(keys)} sensor tensors averaged over {len(models)} models')
    return out_path


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('models', type=Path, nargs='+', help='model directories, one lineage')
    ap.add_argument('--name', required=True, help="the new model's name (its manifest's)")
    ap.add_argument('--out', type=Path, required=True, help='the model directory to write')
    args = ap.parse_args()
    if len(args.models) < 2:
        ap.error('give two models or more')
    checkpoint = averaged_checkpoint(args.models, args.name, args.out / 'checkpoint.pt')
    export(checkpoint, args.out)
    checkpoint.unlink()


if __name__ == '__main__':
    main()
