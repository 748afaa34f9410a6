#!/usr/bin/env python3
"""Reference DEnKF step in numpy + onnxruntime: the parity oracle of the Rust core.

Same ONNX files, same manifest normalisation, same masks, same starting ensemble; the EnKF update
written independently with numpy.linalg.solve:

    A  = X - mean(X)        HA = HX - mean(HX)
    S  = HA^T HA / (E-1) + diag(r)
    K  = A^T HA S^-1 / (E-1)
    X <- X + (Y - HX) K^T                (members are rows here: X is [E, S])

Sub-commands
  compare DIR     read the exchange a Rust test wrote into DIR (exchange.json + raw little-endian
                  arrays, see tests/onnx_models.rs) and recompute every step twice:
                  one-step  (from Rust's members of the previous step) and
                  free-run  (from the start ensemble only, Python's own members thereafter).
                  Prints one JSON line with the largest absolute differences (model units) and
                  exits 1 when one exceeds --tol (default 1e-5).
  bench           time full steps of this reference (masks from numpy: 16 random bits compared to
                  a threshold, as in Rust) and print JSON; used by benches/denkf_step_compare.py.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import onnxruntime as ort

F32 = np.float32
F64 = np.float64


class Reference:
    """The four sessions and the manifest's statistics."""

    def __init__(self, models_dir: str, ensemble_size: int, threads: int = 1):
        with open(os.path.join(models_dir, "manifest.json")) as f:
            self.manifest = json.load(f)
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3
        self.sessions = {}
        for key, spec in self.manifest["modules"].items():
            path = os.path.join(models_dir, spec["file"])
            self.sessions[key] = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        n = self.manifest["normalisation"]
        self.obs_mean, self.obs_std = np.array(n["obs"]["mean"], F64), np.array(n["obs"]["std"], F64)
        self.act_mean, self.act_std = np.array(n["action"]["mean"], F64), np.array(n["action"]["std"], F64)
        self.E = ensemble_size
        self.masks = {k: [(m["name"], m["size"], m["p"]) for m in v.get("masks", [])]
                      for k, v in self.manifest["modules"].items()}
        noise_inputs = [t["name"] for t in self.manifest["modules"]["noise"]["inputs"]]
        self.noise_input = "features" if "features" in noise_inputs else "obs_latent"

    # --- the four modules, members as rows ---------------------------------------------------
    def transition(self, X: np.ndarray, action: np.ndarray, rate_hz: float, masks: dict) -> np.ndarray:
        a = ((np.asarray(action, F64) - self.act_mean) / self.act_std).astype(F32)
        feeds = {
            "state": X.astype(F32),
            "action": np.ascontiguousarray(np.broadcast_to(a, (self.E, a.size))),
            "rate_hz": np.full((self.E, 1), F32(rate_hz), F32),
            **masks,
        }
        return self.sessions["transition"].run(["state_next"], feeds)[0].astype(F64)

    def sensor(self, obs: np.ndarray, labels, present, masks: dict):
        y = ((np.asarray(obs, F64) - self.obs_mean) / self.obs_std).astype(F32)
        slots = len(labels)
        feeds = {
            "obs": np.ascontiguousarray(np.broadcast_to(y, (self.E, y.size))),
            "imu_location": np.ascontiguousarray(np.broadcast_to(np.asarray(labels, F32), (self.E, slots))),
            "imu_present": np.ascontiguousarray(np.broadcast_to(np.asarray(present, F32), (self.E, slots))),
            **masks,
        }
        latent, features = self.sessions["sensor"].run(["obs_latent", "features"], feeds)
        return latent.astype(F64), features.astype(F64)

    def observation(self, X: np.ndarray) -> np.ndarray:
        return self.sessions["observation"].run(["obs_pred"], {"state": X.astype(F32)})[0].astype(F64)

    def noise(self, features: np.ndarray, latent: np.ndarray) -> np.ndarray:
        src = features if self.noise_input == "features" else latent
        r = self.sessions["noise"].run(["r_diag"], {self.noise_input: src.astype(F32)})[0]
        return r.astype(F64).mean(axis=0)  # one diagonal: the member mean

    # --- the update ----------------------------------------------------------------------------
    @staticmethod
    def update(X: np.ndarray, HX: np.ndarray, Y: np.ndarray, r: np.ndarray) -> np.ndarray:
        E = X.shape[0]
        A = X - X.mean(axis=0)
        HA = HX - HX.mean(axis=0)
        S = HA.T @ HA / (E - 1) + np.diag(r)
        C = A.T @ HA / (E - 1)  # S x O cross covariance
        K = np.linalg.solve(S, C.T).T  # C S^-1 (S symmetric)
        return X + (Y - HX) @ K.T

    def step(self, X, action, rate_hz, masks_t, obs=None, labels=None, present=None, masks_s=None):
        """One filter step; returns (prior, posterior, r or None)."""
        prior = self.transition(X, action, rate_hz, masks_t)
        if obs is None:
            return prior, prior, None
        HX = self.observation(prior)
        Y, feats = self.sensor(obs, labels, present, masks_s)
        r = self.noise(feats, Y)
        return prior, self.update(prior, HX, Y, r), r

    # --- masks like the Rust sampler (different stream, same rule) -----------------------------
    def draw_masks(self, module: str, rng: np.random.Generator) -> dict:
        out = {}
        for name, size, p in self.masks[module]:
            t = int(round(p * 65536))
            bits = rng.integers(0, 65536, size=(self.E, size), dtype=np.uint16)
            out[name] = np.where(bits >= t, F32(1.0 / (1.0 - p)), F32(0.0)).astype(F32)
        return out


def load(dirname: str, name: str, dtype, shape) -> np.ndarray:
    a = np.fromfile(os.path.join(dirname, name), dtype=np.dtype(dtype).newbyteorder("<"))
    return a.reshape(shape)


def compare(args) -> int:
    d = args.dir
    with open(os.path.join(d, "exchange.json")) as f:
        ex = json.load(f)
    E, T, S, O = ex["ensemble_size"], ex["steps"], ex["state_dim"], ex["obs_dim"]
    A, Y30, slots = ex["action_dim"], ex["obs_raw_dim"], ex["imu_slots"]
    ref = Reference(ex["models_dir"], E)
    start = load(d, "start.f64", F64, (E, S))
    actions = load(d, "actions.f64", F64, (T, A))
    rates = load(d, "rates.f64", F64, (T,))
    has_obs = load(d, "has_obs.u8", np.uint8, (T,))
    obs = load(d, "obs.f64", F64, (T, Y30))
    labels = load(d, "labels.f32", F32, (T, slots))
    present = load(d, "present.f32", F32, (T, slots))
    members = load(d, "members.f64", F64, (T, E, S))
    priors = load(d, "prior.f64", F64, (T, E, S))
    rs = load(d, "r.f64", F64, (T, O))
    masks = {}
    for module in ("transition", "sensor"):
        for m in ex["masks"][module]:
            masks[(module, m["name"])] = load(d, f"mask_{module}_{m['name']}.f32", F32, (T, E, m["size"]))

    def masks_at(module, t):
        return {name: masks[(module, name)][t] for (mod, name) in masks if mod == module}

    one_step = free_run = prior_diff = r_rel = 0.0
    worst_step = -1
    X_free = start.copy()
    updates = 0
    for t in range(T):
        o = obs[t] if has_obs[t] else None
        kw = dict(obs=o, labels=labels[t], present=present[t], masks_s=masks_at("sensor", t))
        X_prev = start if t == 0 else members[t - 1]
        prior, post, r = ref.step(X_prev, actions[t], rates[t], masks_at("transition", t), **kw)
        prior_diff = max(prior_diff, float(np.abs(prior - priors[t]).max()))
        diff = float(np.abs(post - members[t]).max())
        if diff > one_step:
            one_step, worst_step = diff, t
        if r is not None:
            updates += 1
            r_rel = max(r_rel, float((np.abs(r - rs[t]) / rs[t]).max()))
        _, X_free, _ = ref.step(X_free, actions[t], rates[t], masks_at("transition", t), **kw)
        free_run = max(free_run, float(np.abs(X_free - members[t]).max()))
    result = {
        "steps": T,
        "updates": updates,
        "ensemble_size": E,
        "tolerance_abs_model_units": args.tol,
        "prior_max_abs": prior_diff,
        "one_step_max_abs": one_step,
        "one_step_worst_step": worst_step,
        "free_run_max_abs": free_run,
        "r_max_rel": r_rel,
        "members_max_abs_value": float(np.abs(members).max()),
    }
    result["ok"] = bool(one_step <= args.tol and free_run <= args.tol and prior_diff <= args.tol)
    print(json.dumps(result))
    return 0 if result["ok"] else 1


def bench_reference(models: str, ensembles, steps=200, reps=5, warmup=20, threads=1, seed=0) -> list:
    """Per-step time of this reference: predict + update every step (all IMUs present, 10 Hz).

    Returns one dict per E: median and best step time over `reps` runs of `steps` steps, and the
    median time of the four module calls (onnxruntime `run` plus the Python glue around them).
    """
    results = []
    for E in ensembles:
        ref = Reference(models, E, threads=threads)
        rng = np.random.default_rng(seed)
        S = ref.manifest["dims"]["state"]
        labels = ref.manifest["trained"]["imu_labels"][0]
        present = [1.0] * len(labels)
        X = rng.standard_normal((E, S)) * 0.1
        action = np.full(ref.manifest["dims"]["action"], 100.0)
        obs = np.array(ref.manifest["normalisation"]["obs"]["mean"], F64)
        calls = [0.0]

        def one(X):
            mt = ref.draw_masks("transition", rng)
            ms = ref.draw_masks("sensor", rng)
            t0 = time.perf_counter()
            prior = ref.transition(X, action, 10.0, mt)
            HX = ref.observation(prior)
            Y, feats = ref.sensor(obs, labels, present, ms)
            r = ref.noise(feats, Y)
            calls[0] += time.perf_counter() - t0
            return Reference.update(prior, HX, Y, r)

        for _ in range(warmup):
            X = one(X)
        runs = []
        for _ in range(reps):
            calls[0] = 0.0
            t0 = time.perf_counter()
            for _ in range(steps):
                X = one(X)
            runs.append(((time.perf_counter() - t0) / steps, calls[0] / steps))
        if not np.isfinite(X).all():
            raise RuntimeError(f"reference ensemble became non-finite at E={E}")
        runs.sort()
        med = runs[len(runs) // 2]
        results.append({"ensemble_size": E, "step_s_median": med[0], "step_s_best": runs[0][0],
                        "module_calls_s_median": med[1]})
    return results


def bench(args) -> int:
    results = bench_reference(args.models, args.ensemble, args.steps, args.reps, args.warmup,
                              args.threads, args.seed)
    print(json.dumps({"reference": "numpy+onnxruntime", "threads": args.threads, "results": results}))
    return 0


def main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare")
    c.add_argument("dir")
    c.add_argument("--tol", type=float, default=1e-5)
    b = sub.add_parser("bench")
    b.add_argument("--models", required=True)
    b.add_argument("--ensemble", type=int, nargs="+", default=[8, 32, 128, 512])
    b.add_argument("--steps", type=int, default=200)
    b.add_argument("--reps", type=int, default=5)
    b.add_argument("--warmup", type=int, default=20)
    b.add_argument("--threads", type=int, default=1)
    b.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    return compare(args) if args.cmd == "compare" else bench(args)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
