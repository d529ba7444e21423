"""Per-decision latency of ``ours_shield`` against ``ours`` (8 SVs, one CPU thread).

One ``ours`` decision is what :class:`~intent_decision.planning.pipeline.IntentAgentPolicy`
does per step (numpy backend, intentions + maneuver); one ``ours_shield`` decision adds
the trajectory decoder and the shield's rollouts of all five maneuvers against the
decoded and the constant-velocity futures
(the prediction shield as the safety layer of
:class:`~intent_decision.planning.pipeline.DecisionPipeline`). The tables are those of real
episodes of the scenario (the shipped seed-1 checkpoint driving, seeds 900000..), replayed
in order, each policy reset at every episode start; the two modes take turns in blocks of
50 decisions after 100 warm-up decisions each. Target: p99 <= 2 ms with the shield.

Usage: ``python bench/bench_shield.py [--scenario intersection_v1] [--decisions 1000]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.policies import start_episode
from intent_decision.scenarios import make_env, scenario_names


def episode_tables(scenario: str, policy, n: int) -> list[tuple[bool, np.ndarray]]:
    """At least ``n`` tables ``(episode_start, table)`` of episodes ``policy`` drives."""
    env = make_env(scenario)
    out: list[tuple[bool, np.ndarray]] = []
    seed = 900000
    while len(out) < n:
        table, _ = env.reset(seed=seed)
        start_episode(policy, env, seed)
        first = True
        while True:
            out.append((first, table.copy()))
            first = False
            table, _, term, trunc, _ = env.step(policy.act(table))
            if term or trunc:
                break
        seed += 1
    env.close()
    return out


def measure(policies: dict, tables: list, decisions: int, block: int = 50) -> dict:
    """Latencies [ms] per mode, the modes taking turns in blocks of ``block``."""
    lat = {name: [] for name in policies}
    pos = dict.fromkeys(policies, 0)

    def run(name: str, count: int, keep: bool) -> None:
        pol = policies[name]
        for _ in range(count):
            start, table = tables[pos[name] % len(tables)]
            pos[name] += 1
            if start:
                pol.reset(0)
            t0 = time.perf_counter()
            pol.act(table)
            if keep:
                lat[name].append((time.perf_counter() - t0) * 1e3)

    for name in policies:
        run(name, 100, keep=False)
    while min(len(v) for v in lat.values()) < decisions:
        for name in policies:
            run(name, block, keep=True)
    return {k: np.asarray(v[:decisions]) for k, v in lat.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="intersection_v1", choices=scenario_names())
    parser.add_argument("--decisions", type=int, default=1000, help="per mode")
    parser.add_argument(
        "--compare",
        default=None,
        metavar="OPTIONS",
        help="also time the shield with these options (key=value,... of ShieldConfig)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    ckpt = f"checkpoints/{args.scenario}/ours_seed1.pt"
    policies = {
        "ours": load_policy(ckpt, args.scenario),
        "ours_shield": load_policy(f"shield:{ckpt}", args.scenario),
    }
    if args.compare:
        policies[args.compare] = load_policy(f"shield:{ckpt},{args.compare}", args.scenario)
    tables = episode_tables(args.scenario, load_policy(f"shield:{ckpt}", args.scenario), 400)
    lat = measure(policies, tables, args.decisions)
    print(f"{args.scenario}, 8 SVs, {args.decisions} decisions per mode, {len(tables)} tables")
    for name, x in lat.items():
        print(f"  {name:12s} median {np.median(x):.3f} ms  p99 {np.percentile(x, 99):.3f} ms")
    extra = np.median(lat["ours_shield"]) - np.median(lat["ours"])
    print(f"  shield + decoding add {extra:.3f} ms (median)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
