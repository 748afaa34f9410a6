#!/usr/bin/env python3
"""Per-step time of the DEnKF with a shipped model (default: the default params' `model_dir`)
against its compute limit, written to models/BENCHMARKS-shipped.md.

    .venv/bin/python benches/shipped_step.py [--models models/NAME] [--rate-hz 30]
    SHIPPED_BENCH_SIZES=32 .venv/bin/python benches/shipped_step.py   # one E only

A rate-band set (`bands.json`) is benched with the model the node loads at `--rate-hz` (default
the default params' rate).

Runs `cargo bench --bench denkf_step` on that model directory (its own timing loop, criterion
skipped) with the large-MatMul calibration in the same process before each E, and computes the
step's FLOPs from the ONNX graphs with their shapes inferred at batch E (2 x the multiply-adds of
every Gemm/MatMul against a weight, the per-IMU encoder's rows included, plus the update's and
the free-motion model's at batch 1).
The limit is FLOPs / the best single-thread MatMul rate seen; the target is Rust / limit <= 2 at
E = 32. The Python and PyTorch columns of models/BENCHMARKS.md mirror the paper-sized test graphs
node for node and are not made for other architectures.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys

import numpy as np
import onnx
from onnx import shape_inference

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benches"))
sys.path.insert(0, ROOT)
from denkf_step_compare import matmul_model, matmul_rate  # noqa: E402
from models.training import rate_bands  # noqa: E402

# The default params (launch_configs/arm_default.yaml, src/params.rs).
DEFAULT_MODEL_DIR = "models/denkf-pe-te-bands"
DEFAULT_RATE_HZ = 30.0
SIZES = [int(e) for e in os.environ.get("SHIPPED_BENCH_SIZES", "8,32,128").split(",")]


def module_flops(path: str, e: int) -> float:
    """2 x multiply-adds of every Gemm/MatMul with a weight initializer, at batch `e`."""
    model = onnx.load(path)
    for value in model.graph.input:
        for dim in value.type.tensor_type.shape.dim:
            if dim.dim_param:
                dim.dim_value = e
    model = shape_inference.infer_shapes(model)
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in list(model.graph.value_info) + list(model.graph.input)}
    inits = {i.name: list(i.dims) for i in model.graph.initializer}
    macs = 0
    for node in model.graph.node:
        if node.op_type in ("Gemm", "MatMul") and node.input[1] in inits:
            k, n = inits[node.input[1]]
            rows = int(np.prod(shapes[node.input[0]][:-1])) if node.input[0] in shapes else e
            macs += rows * k * n
    return 2.0 * macs


def step_flops(models: str, e: int):
    with open(os.path.join(models, "manifest.json")) as f:
        manifest = json.load(f)
    split = {k: module_flops(os.path.join(models, spec["file"]), e)
             for k, spec in manifest["modules"].items()}
    # The free-motion model (the contact score's reference) runs once per step, batch 1.
    if "free_motion" in manifest:
        split["free_motion"] = module_flops(
            os.path.join(models, manifest["free_motion"]["module"]["file"]), 1)
    s, o = manifest["dims"]["state"], manifest["dims"]["obs_latent"]
    split["update"] = 2.0 * e * (s + 2 * o) + 2.0 * o * o * e + 4.0 * s * o * e + o ** 3 / 3.0 \
        + 2.0 * o * o * s
    return sum(split.values()), split, manifest


def main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", default=os.path.join(ROOT, DEFAULT_MODEL_DIR))
    p.add_argument("--rate-hz", type=float, default=DEFAULT_RATE_HZ,
                   help="the rate that picks a rate-band set's model")
    p.add_argument("--out", default=os.path.join(ROOT, "models", "BENCHMARKS-shipped.md"))
    args = p.parse_args(argv)
    given = os.path.abspath(args.models)
    models = os.path.abspath(rate_bands.model_dir_at(given, args.rate_hz))
    name = f"`{os.path.relpath(models, ROOT)}`"
    if models != given:
        name += f" (the {args.rate_hz:g} Hz band of `{os.path.relpath(given, ROOT)}`)"
    rates = [matmul_rate()]
    mm = os.path.join(ROOT, "target", "denkf_step", "matmul_1024.onnx")
    os.makedirs(os.path.dirname(mm), exist_ok=True)
    onnx.save_model(matmul_model(1024), mm)
    summary = os.path.join(ROOT, "target", "denkf_step", "shipped.json")
    env = dict(os.environ, DENKF_BENCH_MODELS=models, DENKF_BENCH_SKIP_CRITERION="1",
               DENKF_BENCH_MATMUL=mm, DENKF_BENCH_OUT=summary,
               DENKF_BENCH_SIZES=",".join(map(str, SIZES)))
    cmd = ["cargo", "bench", "-j", "1", "--bench", "denkf_step"]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, env=env, check=True)
    rates.append(matmul_rate())
    with open(summary) as f:
        rust = {r["ensemble_size"]: r for r in json.load(f)["results"]}
    peak = max([r[0] for r in rates] + [r["matmul_gflops_best"] for r in rust.values()
                                       if r.get("matmul_gflops_best")])
    lines = [
        f"# DEnKF step with the shipped model {name}",
        "",
        "Regenerate: `.venv/bin/python benches/shipped_step.py` (see its docstring). One ONNX",
        "Runtime intra-op thread; a step = predict all members, observation, sensor (with its",
        "observation window) and noise models, EnKF update, contact score.",
        "",
        f"Measured {datetime.datetime.now():%Y-%m-%d %H:%M}, load average "
        f"{os.getloadavg()[0]:.1f}; best large-MatMul rate {peak:.1f} GFLOP/s (1 thread).",
        "",
        "| E | Rust median / fastest (µs) | in ORT (median) | MFLOP/step | limit (µs) | "
        "Rust / limit (median / fastest) |",
        "|---|---|---|---|---|---|",
    ]
    verdict = None
    for e in SIZES:
        r = rust[e]
        flops, split, manifest = step_flops(models, e)
        limit = flops / (peak * 1e9)
        med, fast = r["step_s_median"], r["step_s_best"]
        lines.append(f"| {e} | {med * 1e6:.1f} / {fast * 1e6:.1f} | "
                     f"{100 * r['ort_s_median'] / med:.1f} % | {flops / 1e6:.2f} | "
                     f"{limit * 1e6:.1f} | {med / limit:.2f} / {fast / limit:.2f} |")
        if e == 32:
            verdict = (fast / limit, med / limit, split)
    if verdict:
        ratio_fast, ratio_med, split = verdict
        lines += ["", "FLOPs at E = 32: " + ", ".join(
            f"{k} {v / 1e6:.2f} M" for k, v in split.items()) + ".", "",
            f"Target at E = 32: Rust / limit <= 2 (fastest run; median): {ratio_fast:.2f}; "
            f"{ratio_med:.2f} - {'met' if ratio_fast <= 2 else 'not met'}."]
    with open(args.out, "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
