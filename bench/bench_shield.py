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
import functools
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _blocks import alternating_blocks, episode_tables

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.policies import start_episode
from intent_decision.scenarios import scenario_names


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
    driver = load_policy(f"shield:{ckpt}", args.scenario)
    start = functools.partial(start_episode, driver)
    tables = episode_tables(args.scenario, start, driver.act, 400)
    deciders = {name: (functools.partial(p.reset, 0), p.act) for name, p in policies.items()}
    lat = alternating_blocks(deciders, tables, args.decisions)
    print(f"{args.scenario}, 8 SVs, {args.decisions} decisions per mode, {len(tables)} tables")
    for name, x in lat.items():
        print(f"  {name:12s} median {np.median(x):.3f} ms  p99 {np.percentile(x, 99):.3f} ms")
    extra = np.median(lat["ours_shield"]) - np.median(lat["ours"])
    print(f"  shield + decoding add {extra:.3f} ms (median)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
