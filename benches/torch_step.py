#!/usr/bin/env python3
"""The DEnKF step in PyTorch eager mode, with the weights of the ONNX test models: the PyTorch
column of models/BENCHMARKS.md (needs requirements-train.txt: `scripts/setup.sh --train`).

    .venv/bin/python benches/torch_step.py parity                 # torch vs onnxruntime, asserts 1e-5
    .venv/bin/python benches/torch_step.py bench --ensemble 8 32  # parity first, then timing; JSON

The four modules are torch `nn.Module`s that mirror the graphs of models/tools/make_test_models.py
node for node (Gemm = nn.Linear with the Gemm's [out, in] weight, LeakyReLU 0.01, masks as a
multiplication by an input, the IMU positional embedding as a table lookup added to the inputs
and `imu_present` spread over each IMU's 6 columns, the rate's temporal embedding folded into the
first merged Gemm through the midpoint steps, as in the graph). The weights are read from the ONNX
initializers with `onnx.numpy_helper`; the graph's op sequence is checked first, so a change to
the test models fails here instead of silently timing another network.

A step (as tests/interop/denkf_reference.py and benches/denkf_step.rs time it): draw the masks,
normalise action and observation, transition of all E members, observation model, sensor model,
noise model (the member mean of r_diag), EnKF update in float64 with torch.linalg.solve. One torch
thread, `torch.inference_mode()`. Masks: 16 random bits (torch.randint) compared to
round(p * 65536), as in the Rust node and the numpy reference, NOT torch.bernoulli / nn.Dropout
as in the authors' training code (TOOLCHAIN.md measured those ~10x slower in a training step; at
these mask sizes, [E, 128..256], the `bench` output's masks_s_per_step_e32 shows both draws cost
about the same here, the per-op overhead dominating).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn
import torch.nn.functional as F

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODELS = os.path.join(ROOT, "models", "test-paper-sized")
SLOPE = 0.01
PARITY_TOL = 1e-5


def set_threads(n: int = 1) -> None:
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(n)
    except RuntimeError:  # already set in this process
        pass


# --- reading the graphs --------------------------------------------------------------------------
class OnnxGraph:
    """The nodes and initializers of one ONNX file."""

    def __init__(self, path: str):
        self.model = onnx.load(path)
        self.nodes = list(self.model.graph.node)
        self.inits = {i.name: numpy_helper.to_array(i) for i in self.model.graph.initializer}

    def ops(self) -> list[str]:
        return [n.op_type for n in self.nodes]

    def expect_ops(self, want: list[str], what: str) -> None:
        got = self.ops()
        if got != want:
            raise ValueError(f"{what}: graph ops {got} are not the ones make_test_models.py builds {want}")

    def gemms(self) -> list[nn.Linear]:
        """One nn.Linear per Gemm node, in graph order (Gemm(x, W[out,in], b), transB=1)."""
        out = []
        for n in self.nodes:
            if n.op_type != "Gemm":
                continue
            attrs = {a.name: onnx.helper.get_attribute_value(a) for a in n.attribute}
            if attrs.get("transB", 0) != 1 or attrs.get("transA", 0) != 0 \
                    or attrs.get("alpha", 1.0) != 1.0 or attrs.get("beta", 1.0) != 1.0:
                raise ValueError(f"Gemm {n.name}: attributes {attrs} not transB=1 only")
            w, b = self.inits[n.input[1]], self.inits[n.input[2]]
            lin = nn.Linear(w.shape[1], w.shape[0])
            with torch.no_grad():
                lin.weight.copy_(torch.from_numpy(w.copy()))
                lin.bias.copy_(torch.from_numpy(b.copy()))
            out.append(lin)
        return out

    def const(self, op: str, index: int, occurrence: int = 0) -> torch.Tensor:
        """Initializer that is input `index` of the `occurrence`-th node of type `op`."""
        n = [m for m in self.nodes if m.op_type == op][occurrence]
        return torch.from_numpy(np.array(self.inits[n.input[index]]))

    def attr(self, op: str, name: str, occurrence: int = 0):
        n = [m for m in self.nodes if m.op_type == op][occurrence]
        return next(onnx.helper.get_attribute_value(a) for a in n.attribute if a.name == name)


def lrelu(x: torch.Tensor) -> torch.Tensor:
    return F.leaky_relu(x, SLOPE)


# --- the four modules --------------------------------------------------------------------------
class Transition(nn.Module):
    """state 7->64->64, action 40->64->64, concat + [rate < midpoints] -> 128 (mask_0) -> 128
    (mask_1) -> 7 = u; state_next = state + u."""

    OPS = ["Gemm", "LeakyRelu", "Gemm", "LeakyRelu", "Gemm", "LeakyRelu", "Gemm", "LeakyRelu",
           "Less", "Cast", "Concat", "Gemm", "LeakyRelu", "Mul", "Gemm", "LeakyRelu", "Mul", "Gemm", "Add"]

    def __init__(self, g: OnnxGraph):
        super().__init__()
        g.expect_ops(self.OPS, "transition")
        self.s1, self.s2, self.a1, self.a2, self.merged, self.h, self.u = g.gemms()
        self.register_buffer("midpoints", g.const("Less", 1))  # [1, 3]
        assert all(abs(a - SLOPE) < 1e-9 for a in [g.attr("LeakyRelu", "alpha", i) for i in range(6)])

    def forward(self, state, action, rate_hz, mask_0, mask_1):
        s = lrelu(self.s2(lrelu(self.s1(state))))
        a = lrelu(self.a2(lrelu(self.a1(action))))
        steps = (rate_hz < self.midpoints).to(state.dtype)
        h = lrelu(self.merged(torch.cat([s, a, steps], dim=1))) * mask_0
        h = lrelu(self.h(h)) * mask_1
        return state + self.u(h)


class Sensor(nn.Module):
    """(obs + PE[label - 1]) * spread(imu_present) -> 128 -> 512 -> 512 -> 256 (mask_0) -> 128
    (mask_1) = features -> 7 = obs_latent."""

    OPS = ["Cast", "Sub", "Gather", "Reshape", "MatMul", "Add", "Mul",
           "Gemm", "LeakyRelu", "Gemm", "LeakyRelu", "Gemm", "LeakyRelu",
           "Gemm", "LeakyRelu", "Mul", "Gemm", "LeakyRelu", "Mul", "Gemm"]

    def __init__(self, g: OnnxGraph):
        super().__init__()
        g.expect_ops(self.OPS, "sensor")
        self.l1, self.l2, self.l3, self.l4, self.l5, self.latent = g.gemms()
        self.register_buffer("pe_table", g.const("Gather", 0))  # [20, 6]
        self.register_buffer("spread", g.const("MatMul", 1))  # [5, 30]
        self.one = int(g.const("Sub", 1))
        self.width = int(g.const("Reshape", 1)[1])

    def forward(self, obs, imu_location, imu_present, mask_0, mask_1):
        idx = imu_location.to(torch.int64) - self.one
        pe = self.pe_table[idx].reshape(-1, self.width)
        x = (obs + pe) * (imu_present @ self.spread)
        h = lrelu(self.l3(lrelu(self.l2(lrelu(self.l1(x))))))
        h = lrelu(self.l4(h)) * mask_0
        features = lrelu(self.l5(h)) * mask_1
        return self.latent(features), features


class Observation(nn.Module):
    """state 7->32->32->64->64->7, residual: obs_pred = state + g(state)."""

    OPS = ["Gemm", "LeakyRelu"] * 4 + ["Gemm", "Add"]

    def __init__(self, g: OnnxGraph):
        super().__init__()
        g.expect_ops(self.OPS, "observation")
        self.layers = nn.ModuleList(g.gemms())

    def forward(self, state):
        h = state
        for lin in self.layers[:-1]:
            h = lrelu(lin(h))
        return state + self.layers[-1](h)


class Noise(nn.Module):
    """features 128->16->16->7 = d; r_diag = (d + eps)^2 + floor."""

    OPS = ["Gemm", "LeakyRelu", "Gemm", "LeakyRelu", "Gemm", "Add", "Mul", "Add"]

    def __init__(self, g: OnnxGraph):
        super().__init__()
        g.expect_ops(self.OPS, "noise")
        self.l1, self.l2, self.l3 = g.gemms()
        self.register_buffer("eps", g.const("Add", 1, 0))
        self.register_buffer("floor", g.const("Add", 1, 1))

    def forward(self, features):
        t = self.l3(lrelu(self.l2(lrelu(self.l1(features))))) + self.eps
        return t * t + self.floor


class TorchDenkf:
    """The four modules plus the manifest's statistics and masks; members as rows, float64."""

    def __init__(self, models_dir: str, ensemble_size: int, seed: int = 0):
        with open(os.path.join(models_dir, "manifest.json")) as f:
            self.manifest = m = json.load(f)
        mods = m["modules"]
        if [t["name"] for t in mods["noise"]["inputs"]] != ["features"]:
            raise ValueError("torch mirror: only the test models' noise input `features` is mirrored")
        load = lambda key: OnnxGraph(os.path.join(models_dir, mods[key]["file"]))  # noqa: E731
        self.transition = Transition(load("transition")).eval()
        self.sensor = Sensor(load("sensor")).eval()
        self.observation = Observation(load("observation")).eval()
        self.noise = Noise(load("noise")).eval()
        n = m["normalisation"]
        f64 = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
        self.obs_mean, self.obs_std = f64(n["obs"]["mean"]), f64(n["obs"]["std"])
        self.act_mean, self.act_std = f64(n["action"]["mean"]), f64(n["action"]["std"])
        self.E = ensemble_size
        self.masks = {k: [(x["name"], x["size"], x["p"]) for x in v.get("masks", [])] for k, v in mods.items()}
        self.gen = torch.Generator().manual_seed(seed)

    def draw_masks(self, module: str) -> list[torch.Tensor]:
        """16 random bits per value compared to round(p * 65536) (the cheap way, as in Rust)."""
        out = []
        for _, size, p in self.masks[module]:
            bits = torch.randint(0, 65536, (self.E, size), generator=self.gen, dtype=torch.int32)
            out.append((bits >= int(round(p * 65536))).to(torch.float32) * (1.0 / (1.0 - p)))
        return out

    @staticmethod
    def update(X, HX, Y, r):
        E = X.shape[0]
        A = X - X.mean(dim=0)
        HA = HX - HX.mean(dim=0)
        S = HA.T @ HA / (E - 1) + torch.diag(r)
        C = A.T @ HA / (E - 1)
        K = torch.linalg.solve(S, C.T).T
        return X + (Y - HX) @ K.T

    def step(self, X, action, rate_hz, obs, labels, present, masks_t=None, masks_s=None):
        """One full step from X [E, S] float64; returns the posterior (float64)."""
        E = self.E
        masks_t = self.draw_masks("transition") if masks_t is None else masks_t
        masks_s = self.draw_masks("sensor") if masks_s is None else masks_s
        a = ((action - self.act_mean) / self.act_std).to(torch.float32).expand(E, -1)
        y = ((obs - self.obs_mean) / self.obs_std).to(torch.float32).expand(E, -1)
        prior = self.transition(X.to(torch.float32), a, torch.full((E, 1), float(rate_hz)), *masks_t)
        prior = prior.to(torch.float64)
        HX = self.observation(prior.to(torch.float32)).to(torch.float64)
        latent, features = self.sensor(y, labels.expand(E, -1), present.expand(E, -1), *masks_s)
        r = self.noise(features).to(torch.float64).mean(dim=0)
        return self.update(prior, HX, latent.to(torch.float64), r)


# --- parity with onnxruntime -------------------------------------------------------------------
def parity(models_dir: str = MODELS, E: int = 32, seed: int = 7) -> dict:
    """Largest |torch - onnxruntime| over every module output on the same random inputs and masks,
    and over one full step against the numpy + onnxruntime reference (same masks, same start)."""
    sys.path.insert(0, os.path.join(ROOT, "tests", "interop"))
    from denkf_reference import Reference  # noqa: E402

    ref = Reference(models_dir, E)
    tm = TorchDenkf(models_dir, E)
    rng = np.random.default_rng(seed)
    f32 = np.float32
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    diffs = {}
    with torch.inference_mode():
        for rate in (50.0, 40.0, 20.0, 10.0, 7.5, 3.0):  # every TE row, and the midpoint ties
            state = rng.standard_normal((E, 7)).astype(f32)
            action = rng.standard_normal((E, 40)).astype(f32)
            rates = np.full((E, 1), rate, f32)
            mt = ref.draw_masks("transition", rng)
            want = ref.sessions["transition"].run(None, {"state": state, "action": action, "rate_hz": rates, **mt})[0]
            got = tm.transition(t(state), t(action), t(rates), t(mt["mask_0"]), t(mt["mask_1"])).numpy()
            diffs["transition"] = max(diffs.get("transition", 0.0), float(np.abs(got - want).max()))
        for placement in ref.manifest["trained"]["imu_labels"] + [[20, 1, 3, 17, 8]]:
            obs = rng.standard_normal((E, 30)).astype(f32)
            labels = np.broadcast_to(np.asarray(placement, f32), (E, 5)).copy()
            present = (rng.random((E, 5)) > 0.2).astype(f32)
            ms = ref.draw_masks("sensor", rng)
            want_l, want_f = ref.sessions["sensor"].run(["obs_latent", "features"], {
                "obs": obs, "imu_location": labels, "imu_present": present, **ms})
            got_l, got_f = tm.sensor(t(obs), t(labels), t(present), t(ms["mask_0"]), t(ms["mask_1"]))
            diffs["sensor.obs_latent"] = max(diffs.get("sensor.obs_latent", 0.0), float(np.abs(got_l.numpy() - want_l).max()))
            diffs["sensor.features"] = max(diffs.get("sensor.features", 0.0), float(np.abs(got_f.numpy() - want_f).max()))
            want_r = ref.sessions["noise"].run(None, {"features": want_f})[0]
            got_r = tm.noise(t(want_f)).numpy()
            diffs["noise"] = max(diffs.get("noise", 0.0), float(np.abs(got_r - want_r).max()))
        state = rng.standard_normal((E, 7)).astype(f32)
        want = ref.sessions["observation"].run(None, {"state": state})[0]
        diffs["observation"] = float(np.abs(tm.observation(t(state)).numpy() - want).max())

        # one full step, same start ensemble and masks, against the numpy reference
        labels = ref.manifest["trained"]["imu_labels"][0]
        present = [1.0] * 5
        X = rng.standard_normal((E, 7)) * 0.1
        action = np.full(40, 100.0) + rng.standard_normal(40) * 20.0
        obs = np.array(ref.manifest["normalisation"]["obs"]["mean"]) + rng.standard_normal(30) * 0.3
        mt, ms = ref.draw_masks("transition", rng), ref.draw_masks("sensor", rng)
        _, post_ref, _ = ref.step(X, action, 10.0, mt, obs=obs, labels=labels, present=present, masks_s=ms)
        post = tm.step(t(X), t(action), 10.0, t(obs), torch.tensor(labels, dtype=torch.float32),
                       torch.tensor(present, dtype=torch.float32),
                       masks_t=[t(mt["mask_0"]), t(mt["mask_1"])], masks_s=[t(ms["mask_0"]), t(ms["mask_1"])])
        diffs["full_step_vs_numpy_reference"] = float(np.abs(post.numpy() - post_ref).max())
    worst = max(diffs.values())
    assert worst <= PARITY_TOL, f"torch vs onnxruntime differ by {worst:.3g} > {PARITY_TOL}: {diffs}"
    return {"ensemble_size": E, "max_abs": diffs, "worst_max_abs": worst, "tolerance": PARITY_TOL}


# --- timing ------------------------------------------------------------------------------------
def bench_torch(models_dir: str, ensembles, steps=100, reps=7, warmup=10, seed=0) -> list:
    """Per-step time in torch eager, as bench_reference times the numpy one (all IMUs, 10 Hz)."""
    results = []
    for E in ensembles:
        tm = TorchDenkf(models_dir, E, seed=seed)
        m = tm.manifest
        n_steps = max(10, steps // 4) if E >= 512 else steps
        gen = torch.Generator().manual_seed(seed)
        X = torch.randn((E, m["dims"]["state"]), generator=gen, dtype=torch.float64) * 0.1
        action = torch.full((m["dims"]["action"],), 100.0, dtype=torch.float64)
        obs = torch.tensor(m["normalisation"]["obs"]["mean"], dtype=torch.float64)
        labels = torch.tensor(m["trained"]["imu_labels"][0], dtype=torch.float32)
        present = torch.ones(len(labels), dtype=torch.float32)
        with torch.inference_mode():
            for _ in range(warmup):
                X = tm.step(X, action, 10.0, obs, labels, present)
            runs = []
            for _ in range(reps):
                t0 = time.perf_counter()
                for _ in range(n_steps):
                    X = tm.step(X, action, 10.0, obs, labels, present)
                runs.append((time.perf_counter() - t0) / n_steps)
        if not torch.isfinite(X).all():
            raise RuntimeError(f"torch ensemble became non-finite at E={E}")
        runs.sort()
        results.append({"ensemble_size": E, "steps": n_steps, "reps": reps,
                        "step_s_median": runs[len(runs) // 2], "step_s_best": runs[0]})
    return results


def bench_dropout_masks(E: int = 32, reps: int = 2000) -> dict:
    """Mask cost alone at E: the cheap bits-vs-threshold draw vs F.dropout on a ones tensor
    (what nn.Dropout in the authors' code amounts to); seconds per step (4 masks)."""
    tm = TorchDenkf(MODELS, E)
    sizes = [s for k in ("transition", "sensor") for (_, s, _) in tm.masks[k]]
    ones = [torch.ones(E, s) for s in sizes]
    with torch.inference_mode():
        def cheap():
            tm.draw_masks("transition"), tm.draw_masks("sensor")

        def dropout():
            [F.dropout(o, 0.1, training=True) for o in ones]

        out = {}
        for name, fn in (("bits_vs_threshold", cheap), ("F.dropout", dropout)):
            for _ in range(50):
                fn()
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            out[name] = (time.perf_counter() - t0) / reps
    return out


def main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("parity")
    b = sub.add_parser("bench")
    b.add_argument("--ensemble", type=int, nargs="+", default=[8, 32, 128, 512])
    b.add_argument("--steps", type=int, default=100)
    b.add_argument("--reps", type=int, default=7)
    b.add_argument("--warmup", type=int, default=10)
    b.add_argument("--models", default=MODELS)
    args = p.parse_args(argv)
    set_threads(1)
    par = parity(getattr(args, "models", MODELS))
    out = {"torch": torch.__version__, "threads": torch.get_num_threads(), "parity": par}
    if args.cmd == "bench":
        out["results"] = bench_torch(args.models, args.ensemble, args.steps, args.reps, args.warmup)
        out["masks_s_per_step_e32"] = bench_dropout_masks(32)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
