"""Training pipeline of the DEnKF modules (PyTorch) and their export to the node's ONNX contract.

    .venv/bin/python -m models.training prepare   # protocol bags -> per-tick arrays (`denkf extract`)
    .venv/bin/python -m models.training train --config models/training/configs/denkf-pe-te.json
    .venv/bin/python -m models.training export --checkpoint out/train/denkf-pe-te/checkpoint.pt
    .venv/bin/python -m models.training calibrate --model models/denkf-pe-te   # contact threshold
    .venv/bin/python -m models.training evaluate  # the Rust node in replay on the held-out bags

Modules: `protocol` (held-out placements, rates and run seeds), `prepare` (simulation and
extraction of the data sets), `data` (arrays, normalisation, per-sample placements, windows),
`nets` (the four networks with the positional and temporal embeddings, masks as inputs), `enkf`
(the differentiable EnKF step), `train` (staged pre-training then end-to-end training through the
filter, learning curves), `curves` (their plot), `export` (ONNX + manifest + parity check against
ONNX Runtime), `calibrate` (the contact threshold), `evaluate` (the results table and plot).
"""
