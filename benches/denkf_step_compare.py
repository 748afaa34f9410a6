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
  PyTorch eager  median per-step time of the same step in torch eager mode (benches/torch_step.py:
                 nn.Modules mirroring the four graphs with the ONNX initializers as weights,
                 checked against onnxruntime to 1e-5 first; one torch thread, inference_mode,
                 float64 update with torch.linalg.solve; masks as 16 random bits vs a threshold,
                 not torch.bernoulli / nn.Dropout). Needs requirements-train.txt
                 (`scripts/setup.sh --train`); without torch the column says "not installed".
  memory         peak RSS (/usr/bin/time -v) of `denkf replay` over bags/demo_30hz.mcap with the
                 test models at E = 32 (launch_configs/replay_test_models.yaml, ~1800 steps).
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


def pytorch_eager_step(sizes, steps: int, reps: int):
    """Per-step time of the DEnKF step in torch eager mode at each E (benches/torch_step.py).

    Runs in a child process (torch's own thread pools and libraries stay out of this one, whose
    onnxruntime timings are the reference's); the child first asserts that its torch modules match
    onnxruntime to 1e-5. Returns the child's JSON (parity, results per E, mask costs), or None
    when torch is not installed (requirements-train.txt).
    """
    import importlib.util
    if importlib.util.find_spec("torch") is None:
        return None
    cmd = [sys.executable, os.path.join(ROOT, "benches", "torch_step.py"), "bench",
           "--ensemble", *map(str, sizes), "--steps", str(steps), "--reps", str(reps)]
    print("+", " ".join(cmd), flush=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


REPLAY_CMD = ["target/release/denkf", "replay", "bags/demo_30hz.mcap",
              "--params-file", "launch_configs/replay_test_models.yaml"]


def replay_memory():
    """Peak RSS of `denkf replay` with the test models (E = 32 in its params file), under
    /usr/bin/time -v. Returns {"peak_rss_kb", "steps", "wall"} or None when it cannot run."""
    binary = os.path.join(ROOT, REPLAY_CMD[0])
    if not (os.path.exists("/usr/bin/time") and os.path.exists(binary)):
        return None
    p = subprocess.run(["/usr/bin/time", "-v", *REPLAY_CMD], cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        print(p.stdout[-2000:], p.stderr[-2000:], file=sys.stderr)
        return None
    rss = steps = None
    for line in p.stderr.splitlines():
        if "Maximum resident set size" in line:
            rss = int(line.rsplit(":", 1)[1])
    for line in p.stdout.splitlines():
        if line.startswith("steps:"):
            steps = int(line.split()[1])
    ens = None
    with open(os.path.join(ROOT, REPLAY_CMD[-1])) as f:
        for line in f:
            if line.strip().startswith("ensemble_size:"):
                ens = int(line.split(":")[1])
    return {"peak_rss_kb": rss, "steps": steps, "ensemble_size": ens}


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
    # the binary of the memory figure (the bench profile shares target/release with it)
    cmd = ["cargo", "build", "-j", "1", "--release", "--bin", "denkf"]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True)


def torch_notes(run) -> list:
    if run is None:
        return ["- PyTorch eager: not measured, torch is not installed (`scripts/setup.sh --train`",
                "  installs requirements-train.txt; then rerun this script)."]
    par = run["parity"]
    masks = run.get("masks_s_per_step_e32", {})
    mask_text = ""
    if masks:
        mask_text = ("\n  At E = 32 the four masks alone take "
                     f"{masks['bits_vs_threshold'] * 1e6:.0f} µs per step drawn this way, "
                     f"{masks['F.dropout'] * 1e6:.0f} µs with `F.dropout`.")
    modules = max(v for k, v in par["max_abs"].items() if k != "full_step_vs_numpy_reference")
    full = par["max_abs"]["full_step_vs_numpy_reference"]
    return [
        f"- PyTorch eager: `benches/torch_step.py`, torch {run['torch']}, {run['threads']} thread,",
        "  `inference_mode`; nn.Modules mirroring the four graphs node for node (Gemm = nn.Linear,",
        "  LeakyReLU 0.01, mask Mul, PE lookup and present spread, the folded TE midpoint steps)",
        "  with the ONNX initializers as weights. Parity, asserted in the script before timing",
        f"  (tolerance {par['tolerance']:g}, E = {par['ensemble_size']}, same inputs and masks): largest",
        f"  |torch - onnxruntime| over every module output {modules:.2g}"
        + (" (bit-identical on this machine)" if modules == 0 else "") + ";",
        f"  one full step against the numpy reference (same start and masks) {full:.2g}.",
        "  Same step as the others, update in float64 with `torch.linalg.solve`. Masks drawn the",
        "  cheap way (16 random bits from `torch.randint` vs round(p 65536)), not",
        "  `torch.bernoulli` / `nn.Dropout` as in the authors' code." + mask_text,
        "  vs PyTorch: PyTorch time / Rust time (median / median; fastest / fastest).",
    ]


def memory_notes(mem) -> list:
    if not mem or not mem["peak_rss_kb"]:
        return ["- Memory: not measured (needs /usr/bin/time and target/release/denkf)."]
    kb = mem["peak_rss_kb"]
    return [
        f"- Memory: peak resident set {kb / 1024:.1f} MiB ({kb * 1024 / 1e6:.1f} MB) of the whole `denkf`",
        f"  process with the test models loaded, E = {mem['ensemble_size']}, {mem['steps']} filter steps"
        " (bag read, sync, filter, ONNX Runtime):",
        "  `/usr/bin/time -v " + " ".join(REPLAY_CMD) + "` (\"Maximum resident set size\").",
    ]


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
    loads = [("start", load_before[0])]
    # The MatMul rate is measured before, between and after the other runs; the best is the limit
    # (other jobs on a shared machine only ever make a run slower).
    rates = [matmul_rate()]
    if not args.skip_cargo:
        run_cargo(args.no_criterion)
    with open(args.summary) as f:
        rust = {r["ensemble_size"]: r for r in json.load(f)["results"]}
    loads.append(("after cargo bench", os.getloadavg()[0]))
    rates.append(matmul_rate())
    py = {}
    for E in SIZES:
        steps = max(10, args.steps // 4) if E >= 512 else args.steps
        py[E] = bench_reference(MODELS, [E], steps=steps, reps=args.reps, warmup=10)[0]
        print(f"python reference E={E}: {py[E]['step_s_median'] * 1e6:.1f} us/step", flush=True)
    loads.append(("after the Python reference", os.getloadavg()[0]))
    torch_run = pytorch_eager_step(SIZES, args.steps, args.reps)
    th = {}
    if torch_run is not None:
        th = {r["ensemble_size"]: r for r in torch_run["results"]}
        for E in SIZES:
            print(f"pytorch eager E={E}: {th[E]['step_s_median'] * 1e6:.1f} us/step", flush=True)
        loads.append(("after PyTorch", os.getloadavg()[0]))
    mem = replay_memory()
    if mem:
        print(f"memory: peak RSS {mem['peak_rss_kb'] / 1024:.1f} MiB over {mem['steps']} steps", flush=True)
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
            "PyTorch eager median / fastest (µs) | vs PyTorch |")
    rows.append(head)
    rows.append("|" + "---|" * 12)
    checks = {}
    per_member = []
    for E in SIZES:
        r, q = rust[E], py[E]
        flops, _ = step_flops(E)
        limit = flops / (peak * 1e9)
        step, fast = r["step_s_median"], r["step_s_best"]
        share = r["ort_s_median"] / step
        share_fast = r["ort_s_best"] / fast
        crit = r.get("criterion_median_s")
        speedup, speedup_fast = q["step_s_median"] / step, q["step_s_best"] / fast
        crit_text = "-" if crit is None else f"{crit * 1e6:.1f}"
        if E in th:
            t_med, t_fast = th[E]["step_s_median"], th[E]["step_s_best"]
            torch_text = f"{t_med * 1e6:.1f} / {t_fast * 1e6:.1f}"
            vs_torch = f"{t_med / step:.2f}x / {t_fast / fast:.2f}x"
        else:
            torch_text = vs_torch = "not installed"
        per_member.append((E, fast, step))
        rows.append(
            f"| {E} | {step * 1e6:.1f} / {fast * 1e6:.1f} | {crit_text} | "
            f"{share * 100:.1f} % / {share_fast * 100:.1f} % | "
            f"{(1 - share) * 100:.1f} % / {(1 - share_fast) * 100:.1f} % | "
            f"{q['step_s_median'] * 1e6:.1f} / {q['step_s_best'] * 1e6:.1f} | "
            f"{speedup:.2f}x / {speedup_fast:.2f}x | "
            f"{flops / 1e6:.2f} | {limit * 1e6:.1f} | {step / limit:.2f} / {fast / limit:.2f} | {torch_text} | "
            f"{vs_torch} |")
        if E == 32:
            checks = {
                "Rust / limit <= 2 (fastest run; median)": (fast / limit, step / limit, fast / limit <= 2.0),
                "speed-up over the Python reference >= 1.5 (fastest runs; medians)":
                    (speedup_fast, speedup, speedup_fast >= 1.5),
                "outside ONNX Runtime < 10 % (fastest run; median)":
                    (1 - share_fast, 1 - share, 1 - share_fast < 0.10),
            }
            if E in th:
                checks["speed-up over PyTorch eager >= 3 (fastest runs; medians)"] = (
                    t_fast / fast, t_med / step, t_fast / fast >= 3.0)
    if mem and mem["peak_rss_kb"]:
        mib = mem["peak_rss_kb"] / 1024
        checks["peak resident memory < 100 MB (MiB; MB)"] = (mib, mem["peak_rss_kb"] * 1024 / 1e6,
                                                             mem["peak_rss_kb"] * 1024 < 100e6)
    # Linear in E? Least-squares t = a + b E over the fastest runs, and the cost per member.
    Es = np.array([e for e, _, _ in per_member], float)
    tf = np.array([f for _, f, _ in per_member])
    slope, icpt = np.polyfit(Es, tf, 1)
    resid = np.abs(icpt + slope * Es - tf) / tf
    per_member_text = ", ".join(f"E = {e}: {f / e * 1e6:.2f}" for e, f, _ in per_member)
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
        f"Rust bench): {peak:.1f} GFLOP/s (median of the Python ones {median_rate:.1f}). "
        "Load average (1 min) at each phase: " + ", ".join(f"{n} {v:.1f}" for n, v in loads)
        + "; other engineers' builds and tests share the 2 cores, so medians move between runs.",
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
        *torch_notes(torch_run),
        f"- Linear in E? Rust cost per member (fastest runs, µs per member): {per_member_text}.",
        f"  Least squares t = a + b E over the fastest runs: a = {icpt * 1e6:.0f} µs fixed per step,",
        f"  b = {slope * 1e6:.2f} µs per member; largest deviation from the line {resid.max() * 100:.0f} %"
        f" (at E = {int(Es[resid.argmax()])}). Per member at E = 512 / at E = 32: "
        f"{(tf[-1] / Es[-1]) / (tf[1] / Es[1]):.2f}.",
        "  So linear in E from E = 32 on; below that the fixed cost of the four calls shows.",
        *memory_notes(mem),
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
