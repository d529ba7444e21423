"""Per-call cost of single tensor operations at the decision's sizes (one CPU thread).

Why the numpy engine (``models/numpy_engine.py``) is faster than the TorchScript traces
at 8 SVs: a decision is about a hundred tiny operations, so what each call costs, not
the arithmetic, decides. Prints medians [µs] per call of:

* an ATen op inside a TorchScript trace (a traced chain of 50 small adds, per add);
* the same op in eager torch;
* numpy: a small matmul, an elementwise op, ``mean`` and ``max`` along a 32-long last
  axis, and the mean as a matmul with a constant vector (what the engine's layer norm
  uses instead).

Usage: ``python bench/bench_ops.py [--calls 5000]``
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import torch


def per_call(fn, calls: int, ops: int = 1) -> float:
    """Median [µs] per operation of ``fn`` (which runs ``ops`` of them), over ``calls``."""
    for _ in range(200):
        fn()
    lat = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        fn()
        lat[i] = time.perf_counter_ns() - t0
    return float(np.median(lat)) / 1e3 / ops


def measure(calls: int = 5000) -> dict[str, float]:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((40, 32)).astype(np.float32)  # 8 SVs × 5 tokens × d 32
    w = rng.standard_normal((32, 96)).astype(np.float32)
    c = np.full((32, 1), 1 / 32, np.float32)
    xt = torch.from_numpy(x)

    def chain(t: torch.Tensor) -> torch.Tensor:
        for _ in range(50):
            t = t + 1.0
        return t

    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(chain, (xt,))
    with torch.inference_mode():
        out = {
            "TorchScript trace, per ATen add": per_call(lambda: traced(xt), calls, 50),
            "eager torch add": per_call(lambda: xt + 1.0, calls),
        }
    out.update(
        {
            "numpy matmul (40x32 @ 32x96)": per_call(lambda: x @ w, calls),
            "numpy add": per_call(lambda: x + 1.0, calls),
            "numpy mean, last axis": per_call(lambda: x.mean(-1, keepdims=True), calls),
            "numpy max, last axis": per_call(lambda: x.max(-1, keepdims=True), calls),
            "numpy mean as matmul (x @ 1/32)": per_call(lambda: x @ c, calls),
        }
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000)
    args = parser.parse_args(argv)
    if args.calls < 1:
        parser.error("--calls must be >= 1")
    print(f"median cost per call [us], torch threads 1, {args.calls} calls each")
    for name, us in measure(args.calls).items():
        print(f"  {name:34s} {us:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
