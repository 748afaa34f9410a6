#!/usr/bin/env python3
"""Build the paper-sized *test* models: four ONNX graphs with random weights plus manifest.json.

    .venv/bin/python models/tools/make_test_models.py [--out models/test-paper-sized] [--seed 20240]

The graphs follow the ONNX contract in models/README.md (one file per learned module, float32,
dynamic batch axis "E" = the ensemble size, normalised units, randomness supplied as mask inputs,
the IMU positional embedding and the rate's temporal embedding computed inside the graphs).
They are NOT trained: the weights are drawn from a fixed numpy seed (Xavier-normal, the last
layers scaled down) so that a long filter run stays finite. They exist to test and benchmark the
Rust runtime with the paper's layer sizes. Running the script again gives byte-identical files.

Sizes (LeakyReLU, slope 0.01, after every hidden Gemm; Gemm+LeakyRelu is fused by ONNX Runtime):
  transition  state 7->64->64, action 40->64->64, concat 128 + TE(rate), ->128 (mask_0)
              ->128 (mask_1) ->7 increment u;  state_next = state + u  (the TE row's product
              with the first merged layer is folded into that Gemm, see transition())
  sensor      obs 30 (+PE(labels), * imu_present) ->128->512->512->256 (mask_0) ->128 (mask_1)
              = features F=128, ->7 = obs_latent
  observation state 7->32->32->64->64->7, residual: obs_pred = state + g(state)
  noise       features 128->16->16->7 = d;  r_diag = (d + 1e-3)^2 + sqrt(0.05^2 - 1e-3)  (> 0)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8
LEAKY_SLOPE = 0.01
STATE_DIM = 7
OBS_RAW_DIM = 30
IMU_SLOTS = 5
ACTION_DIM = 40
FEATURE_DIM = 128
OBS_DIM = 7
PE_D_MODEL = 6
PE_POSITIONS = 20
TE_D_MODEL = 128
TE_RATES_HZ = [50.0, 30.0, 10.0, 5.0]
DROPOUT_P = 0.1
NOISE_R = 0.05
NOISE_EPS = 1e-3
TRAINED_PLACEMENTS = [
    [1, 5, 9, 14, 18],
    [2, 6, 10, 13, 17],
    [3, 7, 11, 16, 20],
    [4, 8, 12, 15, 19],
]


def sinusoidal_table(positions: int, d_model: int) -> np.ndarray:
    """The transformer's table: pe[p, 2i] = sin(p / 10000^(2i/d)), pe[p, 2i+1] = cos(...)."""
    pe = np.zeros((positions, d_model), dtype=np.float64)
    pos = np.arange(positions, dtype=np.float64)[:, None]
    div = np.exp(np.arange(0, d_model, 2, dtype=np.float64) * (-math.log(10000.0) / d_model))
    pe[:, 0::2] = np.sin(pos * div)
    pe[:, 1::2] = np.cos(pos * div)
    return pe.astype(np.float32)


class Graph:
    """A tiny builder: weights become initializers, every node gets a readable unique name."""

    def __init__(self, name: str, rng: np.random.Generator):
        self.name = name
        self.rng = rng
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self.inputs: list[onnx.ValueInfoProto] = []
        self.outputs: list[onnx.ValueInfoProto] = []
        self.count = 0

    def fresh(self, stem: str) -> str:
        self.count += 1
        return f"{stem}_{self.count}"

    def input(self, name: str, width: int, batch="E", elem=TensorProto.FLOAT) -> str:
        self.inputs.append(helper.make_tensor_value_info(name, elem, [batch, width]))
        return name

    def output(self, name: str, width: int, batch="E") -> None:
        self.outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [batch, width]))

    def const(self, stem: str, array: np.ndarray) -> str:
        name = self.fresh(stem)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def node(self, op: str, inputs: list[str], out: str | None = None, **attrs) -> str:
        out = out or self.fresh(op.lower())
        self.nodes.append(helper.make_node(op, inputs, [out], name=self.fresh(f"{op}"), **attrs))
        return out

    def linear(self, x: str, fan_in: int, fan_out: int, scale: float = 1.0, out: str | None = None) -> str:
        """Gemm with weight [out, in] (transB=1, as torch exports) and bias, Xavier-normal."""
        std = scale * math.sqrt(2.0 / (fan_in + fan_out))
        w = (self.rng.standard_normal((fan_out, fan_in)) * std).astype(np.float32)
        b = (self.rng.standard_normal(fan_out) * 0.01).astype(np.float32)
        return self.node("Gemm", [x, self.const("W", w), self.const("b", b)], out, transB=1)

    def dense(self, x: str, fan_in: int, fan_out: int, mask: str | None = None, out: str | None = None) -> str:
        """LeakyRelu(Gemm(x)) [* mask]."""
        h = self.node("LeakyRelu", [self.linear(x, fan_in, fan_out)], None if mask else out, alpha=LEAKY_SLOPE)
        if mask is not None:
            h = self.node("Mul", [h, mask], out)
        return h

    def model(self, doc: str) -> onnx.ModelProto:
        graph = helper.make_graph(self.nodes, self.name, self.inputs, self.outputs, self.inits)
        model = helper.make_model(
            graph,
            opset_imports=[helper.make_opsetid("", OPSET)],
            producer_name="tensegrity_denkf make_test_models.py",
            doc_string=doc,
        )
        model.ir_version = IR_VERSION
        onnx.checker.check_model(model, full_check=True)
        return model


def transition(rng: np.random.Generator, variant: str | None = None) -> onnx.ModelProto:
    g = Graph("transition", rng)
    state = g.input("state", STATE_DIM)
    action = g.input("action", ACTION_DIM)
    rate = g.input("rate_hz", 1)
    m0 = g.input("mask_0", 128)
    m1 = g.input("mask_1", 128)
    s = g.dense(g.dense(state, STATE_DIM, 64), 64, 64)
    a = g.dense(g.dense(action, ACTION_DIM, 64), 64, 64)
    # TE: the row of the nearest table rate is added to the merged 128-wide feature m, then the
    # first merged layer computes LeakyRelu(W (m + TE[k]) + b). Folded for speed (5 graph nodes
    # fewer, same function): with the table sorted by decreasing rate, k = the number of
    # midpoints between neighbouring rates that lie above the rate (a tie at a midpoint goes to
    # the earlier row, as ArgMin would), i.e. steps_j = [rate < mid_j] is 1 for j < k, and
    #   W (m + TE[k]) + b = W m + sum_j steps_j W (TE[j+1] - TE[j]) + (b + W TE[0])
    # = one Gemm over concat(m, steps) with W extended by the 3 columns W (TE[j+1] - TE[j]).
    rates = np.array(TE_RATES_HZ, dtype=np.float64)
    assert np.all(np.diff(rates) < 0), "the TE table must be sorted by decreasing rate"
    mids = (rates[:-1] + rates[1:]) / 2.0
    steps = g.node("Cast", [g.node("Less", [rate, g.const("te_midpoints", mids[None, :].astype(np.float32))])],
                   to=TensorProto.FLOAT)
    merged = g.node("Concat", [s, a, steps], axis=1)
    te = sinusoidal_table(len(TE_RATES_HZ), TE_D_MODEL).astype(np.float64)
    std = math.sqrt(2.0 / (128 + 128))
    w = rng.standard_normal((128, 128)) * std
    b = rng.standard_normal(128) * 0.01
    w_ext = np.concatenate([w, w @ (te[1:] - te[:-1]).T], axis=1).astype(np.float32)  # [128, 131]
    b_ext = (b + w @ te[0]).astype(np.float32)
    h = g.node("Gemm", [merged, g.const("W", w_ext), g.const("b", b_ext)], transB=1)
    h = g.node("Mul", [g.node("LeakyRelu", [h], alpha=LEAKY_SLOPE), m0])
    h = g.dense(h, 128, 128, m1)
    u = g.linear(h, 128, STATE_DIM, scale=0.05)
    g.node("Add", [state, u], "state_next")
    g.output("state_next", STATE_DIM)
    return g.model("DEnKF transition f_theta: state_next = state + u(state, action, TE(rate_hz)); masks 0 or 1/(1-p)")


def sensor(rng: np.random.Generator, variant: str | None = None) -> onnx.ModelProto:
    g = Graph("sensor", rng)
    obs = g.input("obs", OBS_RAW_DIM)
    labels = g.input("imu_location", IMU_SLOTS)
    present = g.input("imu_present", IMU_SLOTS)
    m0 = g.input("mask_0", 256)
    m1 = g.input("mask_1", 128)
    # PE row (label - 1) added to each IMU's 6 normalised values.
    idx = g.node("Sub", [g.node("Cast", [labels], to=TensorProto.INT64), g.const("one", np.array(1, dtype=np.int64))])
    pe = g.node("Gather", [g.const("pe_table", sinusoidal_table(PE_POSITIONS, PE_D_MODEL)), idx], axis=0)
    pe = g.node("Reshape", [pe, g.const("shape", np.array([-1, OBS_RAW_DIM], dtype=np.int64))])
    # imu_present [E,5] -> [E,30]: each flag repeated over its IMU's 6 columns; 0 zeroes the IMU.
    spread = np.kron(np.eye(IMU_SLOTS, dtype=np.float32), np.ones((1, OBS_RAW_DIM // IMU_SLOTS), dtype=np.float32))
    keep = g.node("MatMul", [present, g.const("present_spread", spread)])
    x = g.node("Mul", [g.node("Add", [obs, pe]), keep])
    h = g.dense(g.dense(g.dense(x, OBS_RAW_DIM, 128), 128, 512), 512, 512)
    h = g.dense(h, 512, 256, m0)
    g.dense(h, 256, FEATURE_DIM, m1, out="features")
    g.linear("features", FEATURE_DIM, OBS_DIM, out="obs_latent")
    g.output("obs_latent", OBS_DIM)
    g.output("features", FEATURE_DIM)
    return g.model("DEnKF sensor s_xi: (obs + PE(imu_location)) * imu_present -> features -> obs_latent")


def observation(rng: np.random.Generator, variant: str | None = None) -> onnx.ModelProto:
    g = Graph("observation", rng)
    batch = 32 if variant == "fixed-batch" else "E"
    state = g.input("state", STATE_DIM, batch=batch)
    h = g.dense(g.dense(g.dense(g.dense(state, STATE_DIM, 32), 32, 32), 32, 64), 64, 64)
    g.node("Add", [state, g.linear(h, 64, OBS_DIM, scale=0.3)], "obs_pred")
    g.output("obs_pred", OBS_DIM, batch=batch)
    return g.model("DEnKF observation h_psi: obs_pred = state + g(state) (residual test model)")


def noise(rng: np.random.Generator, variant: str | None = None) -> onnx.ModelProto:
    g = Graph("noise", rng)
    if variant == "double-input":
        features = g.node("Cast", [g.input("features", FEATURE_DIM, elem=TensorProto.DOUBLE)], to=TensorProto.FLOAT)
    else:
        features = g.input("features", FEATURE_DIM)
    d = g.linear(g.dense(g.dense(features, FEATURE_DIM, 16), 16, 16), 16, OBS_DIM, scale=0.3)
    t = g.node("Add", [d, g.const("eps", np.array(NOISE_EPS, dtype=np.float32))])
    c = math.sqrt(NOISE_R**2 - NOISE_EPS)
    g.node("Add", [g.node("Mul", [t, t]), g.const("floor", np.array(c, dtype=np.float32))], "r_diag")
    g.output("r_diag", OBS_DIM)
    return g.model("DEnKF noise r_zeta: r_diag = (d + 1e-3)^2 + sqrt(0.05^2 - 1e-3), d = MLP(features)")


def io(name: str, width: int) -> dict:
    return {"name": name, "shape": ["E", width]}


def manifest(seed: int) -> dict:
    def mask(name: str, size: int) -> dict:
        return {"name": name, "size": size, "p": DROPOUT_P}

    return {
        "format_version": 1,
        "name": "test-paper-sized",
        "description": "Untrained random-weight models with the paper's layer sizes, for tests and "
        "benchmarks of the ONNX runtime path. Not an estimator: its estimates mean nothing.",
        "dims": {
            "state": STATE_DIM,
            "obs_raw": OBS_RAW_DIM,
            "imu_slots": IMU_SLOTS,
            "obs_latent": OBS_DIM,
            "action": ACTION_DIM,
            "features": FEATURE_DIM,
        },
        "modules": {
            "transition": {
                "file": "transition.onnx",
                "inputs": [io("state", STATE_DIM), io("action", ACTION_DIM), io("rate_hz", 1),
                           io("mask_0", 128), io("mask_1", 128)],
                "outputs": [io("state_next", STATE_DIM)],
                "masks": [mask("mask_0", 128), mask("mask_1", 128)],
            },
            "sensor": {
                "file": "sensor.onnx",
                "inputs": [io("obs", OBS_RAW_DIM), io("imu_location", IMU_SLOTS), io("imu_present", IMU_SLOTS),
                           io("mask_0", 256), io("mask_1", 128)],
                "outputs": [io("obs_latent", OBS_DIM), io("features", FEATURE_DIM)],
                "masks": [mask("mask_0", 256), mask("mask_1", 128)],
            },
            "observation": {
                "file": "observation.onnx",
                "inputs": [io("state", STATE_DIM)],
                "outputs": [io("obs_pred", OBS_DIM)],
                "masks": [],
            },
            "noise": {
                "file": "noise.onnx",
                "inputs": [io("features", FEATURE_DIM)],
                "outputs": [io("r_diag", OBS_DIM)],
                "masks": [],
            },
        },
        "normalisation": {
            "state": {
                "mean": [0.0, 0.0, -0.55, 0.0, 0.0, 0.0, 1.0],
                "std": [0.05, 0.05, 0.02, 0.1, 0.1, 0.1, 0.05],
            },
            "obs": {
                "mean": [0.0, 0.0, 9.81, 0.0, 0.0, 0.0] * IMU_SLOTS,
                "std": [1.0, 1.0, 1.0, 0.5, 0.5, 0.5] * IMU_SLOTS,
            },
            "action": {"mean": [100.0] * ACTION_DIM, "std": [50.0] * ACTION_DIM},
        },
        "units": {
            "state": ["m", "m", "m", "1", "1", "1", "1"],
            "obs": ["m/s^2", "m/s^2", "m/s^2", "rad/s", "rad/s", "rad/s"] * IMU_SLOTS,
            "action": ["kPa"] * ACTION_DIM,
        },
        "embeddings": {
            "positional": {"d_model": PE_D_MODEL, "positions": PE_POSITIONS},
            "temporal": {"d_model": TE_D_MODEL, "rates_hz": TE_RATES_HZ, "lookup": "nearest"},
        },
        "trained": {"rates_hz": TE_RATES_HZ, "imu_labels": TRAINED_PLACEMENTS},
        "training": {
            "data": "none: random weights (models/tools/make_test_models.py)",
            "seed": seed,
            "epochs": 0,
            "metrics": {"note": "untrained"},
        },
    }


def main(argv: list[str]) -> int:
    here = os.path.dirname(os.path.abspath(__file__))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(here, "..", "test-paper-sized"))
    parser.add_argument("--seed", type=int, default=20240)
    parser.add_argument("--variant", choices=["fixed-batch", "double-input"], default=None,
                        help="write a deliberately broken set (for the start-up error tests)")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    for name, build in [("transition", transition), ("sensor", sensor), ("observation", observation), ("noise", noise)]:
        path = os.path.join(args.out, f"{name}.onnx")
        onnx.save_model(build(rng, args.variant), path)
        print(f"wrote {path} ({os.path.getsize(path)} bytes)")
    path = os.path.join(args.out, "manifest.json")
    with open(path, "w") as f:
        json.dump(manifest(args.seed), f, indent=2)
        f.write("\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
