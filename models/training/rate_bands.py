"""Rate-band sets, read as the node reads them (src/onnx/rate_bands.rs): a directory holding
`bands.json`, which names one model directory per band of filter rates. A band runs from its
`from_hz` (inclusive) up to the next band's; the first starts at 0; a relative `model_dir` is
taken from the set's directory. A model directory (with `manifest.json`) stands for itself."""
import json
import os
from pathlib import Path

RATE_BANDS_FILE = 'bands.json'
MANIFEST_FILE = 'manifest.json'


def is_model(path) -> bool:
    """Whether `path` holds a model (a manifest) or a rate-band set."""
    path = Path(path)
    return (path / MANIFEST_FILE).is_file() or (path / RATE_BANDS_FILE).is_file()


def bands(path):
    """[(from_hz, model directory)] of the set at `path`, ascending; None for a model directory.
    Raises ValueError for a set the node would refuse."""
    path = Path(path)
    if not (path / RATE_BANDS_FILE).is_file():
        return None
    text = json.loads((path / RATE_BANDS_FILE).read_text())
    out = [(float(b['from_hz']), Path(os.path.normpath(path / b['model_dir'])))
           for b in text['bands']]
    starts = [f for f, _ in out]
    if not out or starts[0] != 0.0 or any(b <= a for a, b in zip(starts, starts[1:])):
        raise ValueError(f'{path / RATE_BANDS_FILE}: bands must start at 0 Hz and ascend')
    for _, d in out:
        if not (d / MANIFEST_FILE).is_file():
            raise ValueError(f'{path / RATE_BANDS_FILE}: {d} has no {MANIFEST_FILE}')
    return out


def model_dir_at(path, rate_hz: float) -> Path:
    """The model directory the node loads from `path` at `rate_hz`."""
    set_bands = bands(path)
    if set_bands is None:
        return Path(path)
    return [d for from_hz, d in set_bands if from_hz <= rate_hz][-1]


def model_dirs(path):
    """Every model directory `path` holds: itself, or its set's bands'."""
    set_bands = bands(path)
    return [Path(path)] if set_bands is None else [d for _, d in set_bands]
