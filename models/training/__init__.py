"""Training pipeline of the DEnKF modules (PyTorch) and their export to the node's ONNX contract.

    .venv/bin/python -m models.training prepare  # bags -> per-tick arrays (`denkf extract`)
    .venv/bin/python -m models.training train --config models/training/configs/denkf-pe-te.json
    .venv/bin/python -m models.training export --checkpoint out/train/denkf-pe-te/checkpoint.pt
    .venv/bin/python -m models.training ablation  # the Rust node in replay on held-out bags

Modules: `data` (arrays, normalisation, windows), `nets` (the four networks with the
positional and temporal embeddings, masks as inputs), `enkf` (the differentiable EnKF step),
`train` (staged pre-training then end-to-end training through the filter), `export` (ONNX +
manifest + parity check against ONNX Runtime), `ablation` (the results table).
"""
