"""Per-decision latency of predictor + planner (8 SVs, one CPU thread).

One decision = what :class:`~intent_decision.models.agent.IntentAgentPolicy` does per
step: push the vehicle table into the trajectory buffer, build the 8 SV histories,
spectrogram + spectrum attention net -> intentions, state matrix + actor -> maneuver;
with ``decode_at_inference`` also the trajectory decoder + ISTFT. Prints median and p99
over 1000 decisions for both modes and their ratio (targets: p99 <= 1 ms for
intentions-only; decoding >= 1.5x slower, i.e. what skipping the decoder saves).

Usage: ``python bench/bench_decision.py [CHECKPOINT.pt] [--decisions 1000]`` (without a
checkpoint a randomly initialised default-size model is used; latency does not depend
on the weights).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.models import IntentModel, ModelConfig, save_checkpoint
from intent_decision.models.agent import IntentAgentPolicy


def synthetic_tables(n: int, n_svs: int = 8, seed: int = 0) -> list[np.ndarray]:
    """``n`` consecutive tables of an ego and ``n_svs`` SVs driving along 4 lanes."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-60, 60, n_svs + 1)
    x0[0] = 0.0
    lane = rng.integers(0, 4, n_svs + 1) * 4.0
    speed = rng.uniform(18, 30, n_svs + 1)
    tables = []
    for t in range(n):
        table = np.zeros((1 + n_svs, 8), np.float32)
        table[:, 0] = 1.0
        table[:, 1] = np.arange(1 + n_svs)
        table[:, 2] = x0 + speed * 0.2 * t
        table[:, 3] = lane + 0.3 * np.sin(0.1 * t + np.arange(1 + n_svs))
        table[:, 4] = speed
        table[:, 7] = 1.0
        tables.append(table)
    return tables


def measure(policy: IntentAgentPolicy, tables: list[np.ndarray], warmup: int = 50) -> np.ndarray:
    """Latencies [ms] of ``policy.act`` over ``tables`` (after ``warmup`` decisions)."""
    policy.reset(0)
    for table in tables[:warmup]:
        policy.act(table)
    out = np.empty(len(tables) - warmup)
    for i, table in enumerate(tables[warmup:]):
        t0 = time.perf_counter_ns()
        policy.act(table)
        out[i] = (time.perf_counter_ns() - t0) / 1e6
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?", default=None)
    parser.add_argument("--decisions", type=int, default=1000)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.checkpoint
        if path is None:
            torch.manual_seed(0)
            path = save_checkpoint(
                Path(tmp) / "bench.pt",
                IntentModel(ModelConfig()),
                scenario="straight_road",
                method="ours",
                state_matrix=StateMatrixConfig(),
            )
        policy = IntentAgentPolicy.from_checkpoint(path, None)
    tables = synthetic_tables(args.decisions + 50, policy.agent.n_svs)
    results = {}
    for decode in (False, True):
        policy.decode_at_inference = decode
        results[decode] = measure(policy, tables)
    print(
        f"per-decision latency, {policy.agent.n_svs} SVs, torch threads {torch.get_num_threads()}"
    )
    for decode, name in ((False, "intentions only"), (True, "decode at inference")):
        lat = results[decode]
        print(f"  {name:20s} median {np.median(lat):.3f} ms  p99 {np.percentile(lat, 99):.3f} ms")
    ratio_med = np.median(results[True]) / np.median(results[False])
    ratio_p99 = np.percentile(results[True], 99) / np.percentile(results[False], 99)
    print(f"  decode / intentions-only: median x{ratio_med:.2f}, p99 x{ratio_p99:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
