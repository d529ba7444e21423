"""Per-decision latency of predictor + planner (8 SVs, one CPU thread), per backend.

One decision = what :class:`~intent_decision.planning.pipeline.IntentAgentPolicy` does per
step: push the vehicle table into the trajectory buffer, build the 8 SV histories,
spectrogram + spectrum attention net -> intentions, state matrix + actor -> maneuver;
with ``decode_at_inference`` also the trajectory decoder + ISTFT. Prints median and p99
over 1000 decisions per mode, for each inference backend (``numpy``, the default: fused
weights in numpy; ``torch``: the traced TorchScript graphs; ``onnx``: the checkpoint
exported by :func:`intent_decision.export.export_onnx`, one graph per mode, run in
onnxruntime on one thread, sequentially, with the inputs built from the trajectory buffer
as the other backends build them, plus the arg-max of the logits), and the ratios
(targets: p99 <= 1 ms for intentions-only with the default backend; decoding >= 1.5x
slower, i.e. what skipping the decoder saves). The modes take turns in blocks of 50
decisions (each backend on its own drive), after 100 warm-up decisions each.

Usage: ``python bench/bench_decision.py [CHECKPOINT.pt] [--decisions 1000]
[--backends numpy torch onnx] [--split] [--pause-ms 3 [--busy]]`` (``--split``: the
median cost of each stage of a numpy-backend decision, each timed alone; ``--pause-ms``:
a pause before each timed decision, asleep as a node between states, or spinning with
``--busy``) (without a checkpoint a randomly initialised
default-size model is used; latency does not depend on the weights). ``onnx`` is among
the default backends when onnxruntime and onnx are installed.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.models import IntentModel, ModelConfig, save_checkpoint
from intent_decision.models.agent import BACKENDS, fit_rows
from intent_decision.planning.pipeline import IntentAgentPolicy

#: Backends this bench measures: the agent's, and the exported graph in onnxruntime.
BENCH_BACKENDS: tuple[str, ...] = (*BACKENDS, "onnx")


def _onnx_available() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime"))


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


class OnnxPolicy:
    """:meth:`IntentAgentPolicy.act` with the decision in onnxruntime.

    Pushes the table into its own trajectory buffer, builds the SV histories and masks
    with the agent's code (as the other backends do), runs the exported graph of the
    current mode (``decode_at_inference``: the graph with the decoded trajectories) and
    takes the arg-max of the logits.
    """

    def __init__(self, policy: IntentAgentPolicy, graphs: dict[bool, Path]) -> None:
        import onnxruntime as ort

        self.agent = policy.agent
        self.buffer = TrajectoryBuffer(self.agent.horizon)
        self.decode_at_inference = False
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self.runs = {
            decode: ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            for decode, path in graphs.items()
        }

    def reset(self, seed: int | None = None) -> None:
        self.buffer.reset()

    def act(self, table: np.ndarray) -> int:
        table = np.asarray(table, dtype=np.float32)
        self.buffer.push(table)
        tab = fit_rows(table, self.agent.n_svs)
        hist, mask = self.agent.sv_histories(self.buffer, tab)
        out = self.runs[self.decode_at_inference].run(
            None, {"hist": hist, "mask": mask, "table": tab}
        )
        return int(np.argmax(out[1][0]))


def onnx_policy(checkpoint: str | Path, tmp: str | Path) -> OnnxPolicy:
    """An :class:`OnnxPolicy` of ``checkpoint``: both graphs exported under ``tmp`` (and
    checked against the numpy engine by the export)."""
    from intent_decision.export import export_onnx

    graphs = {
        decode: export_onnx(
            checkpoint, Path(tmp) / f"decision_decode{int(decode)}.onnx", decode=decode
        )
        for decode in (False, True)
    }
    return OnnxPolicy(IntentAgentPolicy.from_checkpoint(checkpoint, None, "numpy"), graphs)


Mode = tuple[str, bool]  # (backend, decode_at_inference)


def measure(
    policies: dict[str, IntentAgentPolicy | OnnxPolicy],
    tables: list[np.ndarray],
    modes: tuple[Mode, ...] | None = None,
    block: int = 50,
    warmup: int = 100,
    pause_s: float = 0.0,
    busy: bool = False,
) -> dict[Mode, np.ndarray]:
    """Latencies [ms] of ``policy.act`` per mode ``(backend, decode_at_inference)``.

    Each backend's policy drives its own pass over ``tables`` (one continuous drive
    each). ``warmup`` decisions in every mode first (the traced graphs optimise
    themselves on their first calls), then the modes take turns in blocks of ``block``
    decisions, in forward and reverse order alternately (ABBA), so every mode sees the
    same machine: when the modes ran one after the other, the first one measured paid
    for the process still warming up (its p99 came out above the decoding mode's).
    ``pause_s`` > 0: a pause before every timed decision, asleep (as a node waits for its
    next state) or, with ``busy``, spinning on the clock.
    """
    if modes is None:
        modes = tuple((b, d) for b in policies for d in (False, True))
    streams = {b: iter(tables) for b in policies}
    for policy in policies.values():
        policy.reset(0)
    for backend, decode in modes:
        policies[backend].decode_at_inference = decode
        for _ in range(warmup):
            policies[backend].act(next(streams[backend]))
    out: dict[Mode, list[float]] = {m: [] for m in modes}
    per_backend = max(sum(m[0] == b for m in modes) for b in policies)
    n_blocks = (len(tables) - warmup * per_backend) // (block * per_backend)
    for b in range(n_blocks):
        for mode in modes if b % 2 == 0 else modes[::-1]:
            policy, stream = policies[mode[0]], streams[mode[0]]
            policy.decode_at_inference = mode[1]
            for _ in range(block):
                table = next(stream)
                if pause_s > 0.0:
                    _pause(pause_s, busy)
                t0 = time.perf_counter_ns()
                policy.act(table)
                out[mode].append((time.perf_counter_ns() - t0) / 1e6)
    return {m: np.asarray(v) for m, v in out.items()}


def _pause(seconds: float, busy: bool) -> None:
    """Sleep ``seconds``, or spin on the clock for as long with ``busy``."""
    if not busy:
        time.sleep(seconds)
        return
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def split(policy: IntentAgentPolicy, tables: list[np.ndarray], n: int = 2000) -> dict[str, float]:
    """Median cost [µs] of each stage of a ``numpy``-backend decision, each timed alone
    in a loop of ``n`` calls on the state reached after driving through ``tables``."""
    from intent_decision.features.state_matrix import state_matrix
    from intent_decision.models.agent import fit_rows
    from intent_decision.models.backends import NumpyBackend
    from intent_decision.models.numpy_engine import fill_history

    agent = policy.agent
    if not isinstance(agent.runtime, NumpyBackend):
        raise ValueError("the split is of the numpy backend")
    engine = agent.runtime.engine
    policy.reset(0)
    for table in tables:
        policy.act(table)
    table = fit_rows(tables[-1], agent.n_svs)
    hist, mask = agent.sv_histories(policy.pipeline.buffer, table)
    sc = agent.config.spectral
    u, _, valid = fill_history(hist, mask, sc)
    p = engine.predictor(hist, mask)[0]
    state = state_matrix(table, agent.state_matrix_config)[None]
    buffer = TrajectoryBuffer(agent.horizon)
    for t in tables:
        buffer.push(t)
    stages = {
        "trajectory buffer push": lambda: buffer.push(table),
        "SV histories": lambda: agent.sv_histories(policy.pipeline.buffer, table),
        "gap filling": lambda: fill_history(hist, mask, sc),
        "spectrum attention net": lambda: engine._intentions(u, mask, valid),
        "state matrix": lambda: state_matrix(table, agent.state_matrix_config),
        "actor": lambda: engine.actor_net(state, p[None]),
        "whole decision (act)": lambda: policy.act(table),
    }
    out = {}
    for name, fn in stages.items():
        lat = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            fn()
            lat.append(time.perf_counter_ns() - t0)
        out[name] = float(np.median(lat)) / 1e3
    return out


def _stats(lat: np.ndarray) -> tuple[float, float]:
    return float(np.median(lat)), float(np.percentile(lat, 99))


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?", default=None)
    parser.add_argument("--decisions", type=int, default=1000, help="per mode")
    parser.add_argument(
        "--backends",
        nargs="+",
        choices=BENCH_BACKENDS,
        default=None,
        help="inference backends to measure (each in both modes; default: numpy torch, "
        "and onnx when onnxruntime is installed)",
    )
    parser.add_argument(
        "--split",
        action="store_true",
        help="also print the median cost of each stage of a numpy-backend decision",
    )
    parser.add_argument(
        "--pause-ms",
        type=float,
        default=0.0,
        help="pause before every timed decision [ms], asleep as a node between two "
        "states (default 0: back to back)",
    )
    parser.add_argument(
        "--busy", action="store_true", help="spin on the clock during --pause-ms instead"
    )
    args = parser.parse_args(argv)
    if args.decisions < 1:
        parser.error("--decisions must be >= 1")
    if args.pause_ms < 0.0:
        parser.error("--pause-ms must be >= 0")
    if args.backends is None:
        args.backends = [b for b in BENCH_BACKENDS if b != "onnx" or _onnx_available()]
    return args


def _print_results(results: dict, backends: list[str]) -> None:
    """Per backend and mode the median and p99, then the ratios between them."""
    for (backend, decode), lat in results.items():
        name = "decode at inference" if decode else "intentions only"
        med, p99 = _stats(lat)
        print(f"  {backend:5s} {name:20s} median {med:.3f} ms  p99 {p99:.3f} ms")
    for backend in backends:
        (m0, q0), (m1, q1) = _stats(results[backend, False]), _stats(results[backend, True])
        print(f"  {backend}: decode / intentions-only: median x{m1 / m0:.2f}, p99 x{q1 / q0:.2f}")


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    backends = list(dict.fromkeys(args.backends))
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
        policies: dict[str, IntentAgentPolicy | OnnxPolicy] = {
            b: onnx_policy(path, tmp)
            if b == "onnx"
            else IntentAgentPolicy.from_checkpoint(path, None, b)
            for b in backends
        }
    block = 50
    decisions = -(-args.decisions // block) * block  # whole blocks per mode
    n_svs = next(iter(policies.values())).agent.n_svs
    tables = synthetic_tables(2 * (decisions + 100), n_svs)
    results = measure(
        policies, tables, block=block, warmup=100, pause_s=args.pause_ms / 1e3, busy=args.busy
    )
    pause = ""
    if args.pause_ms > 0.0:
        pause = f", {'spinning' if args.busy else 'asleep'} {args.pause_ms:g} ms before each"
    print(
        f"per-decision latency, {n_svs} SVs, torch threads {torch.get_num_threads()}, "
        f"{decisions} decisions per mode in alternating blocks of {block}{pause}"
    )
    _print_results(results, backends)
    if args.split and "numpy" in policies:
        print("  numpy decision, each stage alone (median of 2000 calls):")
        for name, us in split(policies["numpy"], tables[:200]).items():
            print(f"    {name:24s} {us:6.1f} us")
    base = backends[0]  # the others against the first (numpy unless left out)
    m0, q0 = _stats(results[base, False])
    for other in backends[1:]:
        m1, q1 = _stats(results[other, False])
        print(f"  intentions only, {other} / {base}: median x{m1 / m0:.2f}, p99 x{q1 / q0:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
