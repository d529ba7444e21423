"""Per-decision latency of predictor + planner (8 SVs, one CPU thread).

One decision = what :class:`~intent_decision.models.agent.IntentAgentPolicy` does per
step: push the vehicle table into the trajectory buffer, build the 8 SV histories,
spectrogram + spectrum attention net -> intentions, state matrix + actor -> maneuver;
with ``decode_at_inference`` also the trajectory decoder + ISTFT. Prints median and p99
over 1000 decisions for both modes and their ratio (targets: p99 <= 1 ms for
intentions-only; decoding >= 1.5x slower, i.e. what skipping the decoder saves). The
two modes take turns in blocks of 50 decisions of one drive, after 100 warm-up
decisions each.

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


def measure(
    policy: IntentAgentPolicy,
    tables: list[np.ndarray],
    modes: tuple[bool, ...] = (False, True),
    block: int = 50,
    warmup: int = 100,
) -> dict[bool, np.ndarray]:
    """Latencies [ms] of ``policy.act`` per ``decode_at_inference`` mode.

    One continuous drive (``tables``): ``warmup`` decisions in every mode first (the
    traced graphs optimise themselves on their first calls), then the modes take turns
    in blocks of ``block`` decisions (ABBA order), so both see the same machine: when
    the modes ran one after the other, the first one measured paid for the process
    still warming up (its p99 came out above the decoding mode's).
    """
    policy.reset(0)
    stream = iter(tables)
    for decode in modes:
        policy.decode_at_inference = decode
        for _ in range(warmup):
            policy.act(next(stream))
    out: dict[bool, list[float]] = {m: [] for m in modes}
    n_blocks = (len(tables) - warmup * len(modes)) // (block * len(modes))
    for b in range(n_blocks):
        for decode in modes if b % 2 == 0 else modes[::-1]:
            policy.decode_at_inference = decode
            for _ in range(block):
                table = next(stream)
                t0 = time.perf_counter_ns()
                policy.act(table)
                out[decode].append((time.perf_counter_ns() - t0) / 1e6)
    return {m: np.asarray(v) for m, v in out.items()}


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
    block = 50
    decisions = -(-args.decisions // block) * block  # whole blocks per mode
    tables = synthetic_tables(2 * (decisions + 100), policy.agent.n_svs)
    results = measure(policy, tables, block=block, warmup=100)
    print(
        f"per-decision latency, {policy.agent.n_svs} SVs, torch threads {torch.get_num_threads()}, "
        f"{len(results[False])} decisions per mode in alternating blocks of {block}"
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
