#!/usr/bin/env python3
"""Side-by-side per-step time of the DEnKF: this Rust core, the numpy + onnxruntime reference,
and the compute limit; writes the table to models/BENCHMARKS.md.

    .venv/bin/python benches/denkf_step_compare.py            # runs `cargo bench --bench denkf_step`
    .venv/bin/python benches/denkf_step_compare.py --skip-cargo   # reuse target/denkf_step/summary.json

Columns, per ensemble size E (paper-sized test models, one intra-op thread everywhere):
  Rust step      median per-step time of the Rust core (benches/denkf_step.rs, its own timing loop;
                 criterion's median is given too); a step = predict + observation, sensor, noise
                 models + EnKF update.
  in ORT         share of that time inside ONNX Runtime's Run (the four calls); the rest is the
                 node's own work: normalisation, masks, conversions, the update, the estimate.
  Python ref     median per-step time of tests/interop/denkf_reference.py (same ONNX files, same
                 session options, numpy update, numpy masks drawn the same way).
  limit          FLOPs of one step (2 x multiply-adds of every Gemm/MatMul at batch E, plus the
                 update's) divided by the single-thread rate of one large ONNX Runtime MatMul
                 (1024 x 1024 x 1024, fp32) measured in the same run.
  PyTorch eager  TODO: not measured, torch is not installed here (see `pytorch_eager_step`).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "interop"))
from denkf_reference import bench_reference  # noqa: E402

MODELS = os.path.join(ROOT, "models", "test-paper-sized")
SIZES = [8, 32, 128, 512]


def matmul_model(n: int = 1024) -> onnx.ModelProto:
    """One fp32 MatMul [n, n] x [n, n] (weights as an initializer)."""
    w = np.random.default_rng(0).standard_normal((n, n)).astype(np.float32)
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["x", "w"], ["y"])], "matmul",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [n, n])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [n, n])],
        [numpy_helper.from_array(w, "w")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model


def matmul_rate(n: int = 1024, reps: int = 15) -> tuple[float, float]:
    """Best and median single-thread fp32 GFLOP/s of one n x n x n ONNX Runtime MatMul."""
    rng = np.random.default_rng(1)
    model = matmul_model(n)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    x = rng.standard_normal((n, n)).astype(np.float32)
    for _ in range(3):
        sess.run(None, {"x": x})
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        sess.run(None, {"x": x})
        times.append(time.perf_counter() - t0)
    times.sort()
    flops = 2.0 * n**3
    return flops / times[0] / 1e9, flops / times[len(times) // 2] / 1e9


def step_flops(E: int) -> tuple[float, dict]:
    """FLOPs of one full step at ensemble size E, and the per-module split."""
    with open(os.path.join(MODELS, "manifest.json")) as f:
        manifest = json.load(f)
    per_module = {}
    for key, spec in manifest["modules"].items():
        model = onnx.load(os.path.join(MODELS, spec["file"]))
        inits = {i.name: i for i in model.graph.initializer}
        macs = 0
        for node in model.graph.node:
            if node.op_type in ("Gemm", "MatMul") and node.input[1] in inits:
                k, n = inits[node.input[1]].dims  # Gemm weights [out, in] or MatMul [in, out]
                macs += k * n
        per_module[key] = 2.0 * E * macs
    S, O = manifest["dims"]["state"], manifest["dims"]["obs_latent"]
    # anomalies, S = HA HA^T, cross covariance, Cholesky, two solves per state column, X += K(Y-HX)
    per_module["update"] = 2.0 * E * (S + 2 * O) + 2.0 * O * O * E + 2.0 * S * O * E + O**3 / 3.0 \
        + 2.0 * O * O * S + 2.0 * S * O * E
    return sum(per_module.values()), per_module


def pytorch_eager_step(E: int):
    """TODO(pytorch): per-step time of the authors' PyTorch DEnKF in eager mode at ensemble size E.

    torch is not installed in this environment (TOOLCHAIN.md: ~3 GB of CUDA wheels). To fill the
    column: build the same four MLPs in torch (load the weights from the ONNX initializers), run
    predict + update with torch.linalg.solve on one thread (torch.set_num_threads(1)) and return
    the median seconds per step. Returns None while torch is absent.
    """
    try:
        import torch  # noqa: F401
    except ImportError:
        return None
    return None  # TODO(pytorch): implement when torch is available


def run_cargo(skip_criterion: bool) -> None:
    env = dict(os.environ)
    if skip_criterion:
        env["DENKF_BENCH_SKIP_CRITERION"] = "1"
    # The bench times this MatMul itself before each E, in the same process as the steps.
    path = os.path.join(ROOT, "target", "denkf_step", "matmul_1024.onnx")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    onnx.save_model(matmul_model(1024), path)
    env["DENKF_BENCH_MATMUL"] = path
    cmd = ["cargo", "bench", "-j", "1", "--bench", "denkf_step"]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, env=env, check=True)


def main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--skip-cargo", action="store_true", help="reuse target/denkf_step/summary.json")
    p.add_argument("--no-criterion", action="store_true", help="cargo bench without the criterion part")
    p.add_argument("--summary", default=os.path.join(ROOT, "target", "denkf_step", "summary.json"))
    p.add_argument("--out", default=os.path.join(ROOT, "models", "BENCHMARKS.md"))
    p.add_argument("--steps", type=int, default=100, help="Python reference steps per run")
    p.add_argument("--reps", type=int, default=7, help="Python reference runs per E")
    args = p.parse_args(argv)

    load_before = os.getloadavg()
    # The MatMul rate is measured before, between and after the other runs; the best is the limit
    # (other jobs on a shared machine only ever make a run slower).
    rates = [matmul_rate()]
    if not args.skip_cargo:
        run_cargo(args.no_criterion)
    with open(args.summary) as f:
        rust = {r["ensemble_size"]: r for r in json.load(f)["results"]}
    rates.append(matmul_rate())
    py = {}
    for E in SIZES:
        steps = max(10, args.steps // 4) if E >= 512 else args.steps
        py[E] = bench_reference(MODELS, [E], steps=steps, reps=args.reps, warmup=10)[0]
        print(f"python reference E={E}: {py[E]['step_s_median'] * 1e6:.1f} us/step", flush=True)
    rates.append(matmul_rate())
    in_bench = [r["matmul_gflops_best"] for r in rust.values() if r.get("matmul_gflops_best")]
    peak = max([r[0] for r in rates] + in_bench)
    median_rate = sorted(r[1] for r in rates)[1]
    print(f"ORT MatMul 1024^3, 1 thread: best {peak:.1f} GFLOP/s (Python calibrations: "
          f"{', '.join(f'{r[0]:.1f}' for r in rates)}; in the Rust bench: "
          f"{', '.join(f'{g:.1f}' for g in in_bench) or 'none'})")
    load_after = os.getloadavg()

    rows = []
    head = ("| E | Rust median / fastest (µs) | criterion (µs) | in ORT | outside ORT | "
            "Python ref median / fastest (µs) | speed-up | MFLOP/step | limit (µs) | Rust / limit | "
            "PyTorch eager |")
    rows.append(head)
    rows.append("|" + "---|" * 11)
    checks = {}
    for E in SIZES:
        r, q = rust[E], py[E]
        flops, _ = step_flops(E)
        limit = flops / (peak * 1e9)
        step, fast = r["step_s_median"], r["step_s_best"]
        share = r["ort_s_median"] / step
        share_fast = r["ort_s_best"] / fast
        crit = r.get("criterion_median_s")
        speedup, speedup_fast = q["step_s_median"] / step, q["step_s_best"] / fast
        torch_s = pytorch_eager_step(E)
        crit_text = "-" if crit is None else f"{crit * 1e6:.1f}"
        torch_text = "TODO" if torch_s is None else f"{torch_s * 1e6:.1f}"
        rows.append(
            f"| {E} | {step * 1e6:.1f} / {fast * 1e6:.1f} | {crit_text} | "
            f"{share * 100:.1f} % / {share_fast * 100:.1f} % | "
            f"{(1 - share) * 100:.1f} % / {(1 - share_fast) * 100:.1f} % | "
            f"{q['step_s_median'] * 1e6:.1f} / {q['step_s_best'] * 1e6:.1f} | "
            f"{speedup:.2f}x / {speedup_fast:.2f}x | "
            f"{flops / 1e6:.2f} | {limit * 1e6:.1f} | {step / limit:.2f} / {fast / limit:.2f} | {torch_text} |")
        if E == 32:
            checks = {
                "Rust / limit <= 2 (fastest run; median)": (fast / limit, step / limit, fast / limit <= 2.0),
                "speed-up over the Python reference >= 1.5 (fastest runs; medians)":
                    (speedup_fast, speedup, speedup_fast >= 1.5),
                "outside ONNX Runtime < 10 % (fastest run; median)":
                    (1 - share_fast, 1 - share, 1 - share_fast < 0.10),
            }
    _, split = step_flops(32)
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    lines = [
        "# DEnKF step benchmarks",
        "",
        "Per-step time of a full filter step (predict all members; observation, sensor and noise",
        "models; EnKF update) with the paper-sized test models (`models/test-paper-sized/`), one",
        "ONNX Runtime intra-op thread. Regenerate with:",
        "",
        "```",
        ".venv/bin/python benches/denkf_step_compare.py",
        "```",
        "",
        "(it runs `cargo bench --bench denkf_step`, then the Python reference and the MatMul",
        "calibration in the same run; `--skip-cargo` reuses `target/denkf_step/summary.json`).",
        "",
        f"Measured {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')} on {cpu}, "
        f"{os.cpu_count()} cores shared with other jobs (load average {load_before[0]:.1f} before, "
        f"{load_after[0]:.1f} after), Python {platform.python_version()}, onnxruntime {ort.__version__}. "
        f"Large-MatMul rate (1 thread, best of {len(rates)} Python calibrations and {len(in_bench)} in the "
        f"Rust bench): {peak:.1f} GFLOP/s (median of the Python ones {median_rate:.1f}).",
        "",
        *rows,
        "",
        "- Rust: median and fastest of 21 runs of 50 steps (E = 512: 15 x 20) from the bench's own",
        "  loop; criterion: criterion's median for the same step; in ORT / outside ORT: time inside",
        "  `Session::run` (the four calls) and the rest. Pairs are median / fastest run; speed-up",
        "  and Rust / limit likewise (median over median, fastest over fastest). On this shared",
        "  2-core machine other jobs slow single runs down: the fastest runs are the least",
        "  disturbed, and the targets are judged on them.",
        "- Python ref: `tests/interop/denkf_reference.py` (numpy + onnxruntime, same files and",
        "  session options), median and fastest of its runs.",
        "- limit: FLOPs / the best large-MatMul rate seen: three calibrations in Python (before,",
        "  between, after) and one in the Rust bench before each E (same process as the steps);",
        "  FLOPs at E = 32: "
        + ", ".join(f"{k} {v / 1e6:.2f} M" for k, v in split.items()) + ".",
        "- PyTorch eager: TODO, torch is not installed here (hook: `pytorch_eager_step` in",
        "  `benches/denkf_step_compare.py`).",
        "",
        "Targets at E = 32:",
        "",
        *[f"- {name}: {v1:.2f}; {v2:.2f} — {'met' if ok else 'NOT met'}"
          for name, (v1, v2, ok) in checks.items()],
        "",
        "Where the time outside ONNX Runtime went at E = 32 (`perf record` of the step loop on",
        "2026-12-12, share of all samples; not regenerated by this script): filter core about",
        "4.5 % (finiteness checks of the model outputs in `DenkfFilter::check_output` ~2 %, the",
        "EnKF update ~1 %, the estimate's statistics ~1.5 %); ONNX node side about 4 % (ChaCha8",
        "bits for the masks ~1.6 %, mask expansion and tie resolution ~1.3 %, f64/f32",
        "conversions ~0.8 %); the rest in libc and the kernel. Inside ONNX Runtime, each `Run`",
        "still makes ~50 C++ heap allocations; none are made on the Rust side once warm.",
        "",
    ]
    text = "\n".join(lines)
    with open(args.out, "w") as f:
        f.write(text)
    print(text)
    print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
