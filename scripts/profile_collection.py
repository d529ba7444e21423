"""Where one rollout's collection time goes in the learner's process (an instrumented run).

Collects ``--steps`` steps per env of the straight road (2 envs) with an untrained
default model and times, per step of the learner's collector: the whole step, its envs'
``env.step``, the traced act call (predictor + actor + sampling of every env of the
process) and the rest (trajectory buffers, state matrices, storing). Timing wrappers add
a few microseconds per call; compare layouts within one run.

Usage: ``python scripts/profile_collection.py [--steps 1024] [--layout collectors ray]``
"""

from __future__ import annotations

import argparse
import time

import torch

from intent_decision.learning import workers
from intent_decision.learning.collectors import make_collector
from intent_decision.learning.config import ENV_LAYOUTS, JointPPOConfig
from intent_decision.learning.joint_ppo import _scenario_info
from intent_decision.learning.rollout import RolloutCollector, scenario_env_factory
from intent_decision.models import IntentModel


def profile(layout: str, steps: int) -> dict[str, float]:
    """Per-step times [ms] of this process's part of a ``layout`` collection."""
    n_svs, dt, state_matrix = _scenario_info("straight_road")
    torch.manual_seed(0)
    model = IntentModel(JointPPOConfig().model_config(n_svs, dt)).eval()
    acc = {"env_step": 0.0, "act_graph": 0.0}
    step, act = workers._step, RolloutCollector._act_graphs

    def timed_step(env, action):
        t0 = time.perf_counter()
        out = step(env, action)
        acc["env_step"] += time.perf_counter() - t0
        return out

    def timed_graphs(self, k):
        graphs = act(self, k)

        class Timed:
            def act(self, *args):
                t0 = time.perf_counter()
                out = graphs.act(*args)
                acc["act_graph"] += time.perf_counter() - t0
                return out

        return Timed()

    collector = make_collector(
        scenario_env_factory("straight_road"), 2, model, state_matrix, 0, layout=layout
    )
    try:
        collector.collect(64)  # warm-up: traces, first episodes
        workers._step, RolloutCollector._act_graphs = timed_step, timed_graphs
        t0 = time.perf_counter()
        collector.collect(steps)
        total = time.perf_counter() - t0
    finally:
        workers._step, RolloutCollector._act_graphs = step, act
        collector.close()
    per = {k: 1000 * v / steps for k, v in acc.items()}
    per["whole_step"] = 1000 * total / steps
    per["rest"] = per["whole_step"] - per["env_step"] - per["act_graph"]
    return per


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1024)
    parser.add_argument("--layout", nargs="+", default=["collectors"], choices=ENV_LAYOUTS)
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    torch.set_num_threads(1)
    print(f"straight_road, 2 envs, {args.steps} steps each; ms per step of the learner's process")
    for layout in args.layout:
        p = profile(layout, args.steps)
        print(
            f"  {layout:11s} whole {p['whole_step']:.2f}  env.step {p['env_step']:.2f}  "
            f"act graph {p['act_graph']:.2f}  rest {p['rest']:.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
