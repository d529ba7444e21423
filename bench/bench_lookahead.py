"""Cost of one decision of the perfect-foresight ``lookahead``, on the scenarios' road and
on highway-env's own road code.

Drives ``--decisions`` decisions of one validation episode (seed ``--seed``) with the
lookahead, first on the scenarios' road (:mod:`intent_decision.scenarios.roads`), then
with :func:`~intent_decision.scenarios.roads.plain_road`, and prints the mean wall time
per decision [s] of each (the same decisions: the roads give the same episodes).

Usage: ``python bench/bench_lookahead.py [--scenario intersection_v1] [--decisions 20]
[--seed 900001]``
"""

from __future__ import annotations

import argparse
import time


def seconds_per_decision(scenario: str, decisions: int, seed: int, plain: bool) -> float:
    """Mean wall time [s] of the lookahead's decisions over the episode's first
    ``decisions`` (fewer if it ends)."""
    from intent_decision.planning.lookahead import LookaheadPolicy
    from intent_decision.scenarios import make_env
    from intent_decision.scenarios.roads import plain_road

    env = make_env(scenario)
    table, _ = env.reset(seed=seed)
    if plain:
        plain_road(env.unwrapped.road)
    policy = LookaheadPolicy(scenario)
    policy.attach_env(env)
    start, n = time.perf_counter(), 0
    for _ in range(decisions):
        table, _, terminated, truncated, _ = env.step(policy.act(table))
        n += 1
        if terminated or truncated:
            break
    env.close()
    return (time.perf_counter() - start) / n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection_v1")
    parser.add_argument("--decisions", type=int, default=20)
    parser.add_argument("--seed", type=int, default=900001)
    args = parser.parse_args(argv)
    if args.decisions < 1:
        parser.error("--decisions must be >= 1")
    fast = seconds_per_decision(args.scenario, args.decisions, args.seed, plain=False)
    plain = seconds_per_decision(args.scenario, args.decisions, args.seed, plain=True)
    print(f"{args.scenario}, lookahead, episode seed {args.seed}, {args.decisions} decisions")
    print(f"  scenarios' road:       {fast:.3f} s per decision")
    print(f"  highway-env's own road: {plain:.3f} s per decision")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
