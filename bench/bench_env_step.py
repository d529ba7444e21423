"""Simulation cost of one training env step, alone and with a second env stepping at once.

Steps ``--steps`` decisions of the scenario with seeded random maneuvers (resetting with
the next training seed at each episode end) in one process, then the same in two
processes at the same time (each its own env, the pair started together), and prints
the mean time per ``env.step`` [ms] of each. On the 2-core VM the two concurrent envs
are slower than one alone: the two cores are not independent (shared caches and the
host), which is what bounds the speed-up of any two-process collection here.

``--plain-road`` adds a line for highway-env's own road code (``plain_road``: its
closest-lane scan and right-of-way pass) beside the scenarios' faster one
(:mod:`intent_decision.scenarios.roads`), one env alone.

Usage: ``python bench/bench_env_step.py [--scenario straight_road] [--steps 1000] [--plain-road]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

from intent_decision.seeding import TrainingSeeds


def env_step_ms(scenario: str, steps: int, stream: int = 0, plain: bool = False) -> float:
    """Mean wall time of one ``env.step`` [ms] over ``steps`` random-maneuver decisions
    (``plain``: with highway-env's own road code)."""
    from intent_decision.scenarios import make_env
    from intent_decision.scenarios.roads import plain_road

    env = make_env(scenario)
    seeds, rng = TrainingSeeds(0, stream), np.random.default_rng(stream)

    def reset() -> None:
        env.reset(seed=seeds.next())
        if plain:
            plain_road(env.unwrapped.road)

    reset()
    total = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        total += time.perf_counter() - t0
        if terminated or truncated:
            reset()
    env.close()
    return 1000.0 * total / steps


def _child(queue, scenario: str, steps: int, stream: int) -> None:
    queue.put((stream, env_step_ms(scenario, steps, stream)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="straight_road")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument(
        "--plain-road", action="store_true", help="also time highway-env's own road code"
    )
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    env_step_ms(args.scenario, 50)  # imports and first-episode set-up, untimed
    alone = env_step_ms(args.scenario, args.steps)
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_child, args=(queue, args.scenario, args.steps, s)) for s in (0, 1)]
    for proc in procs:
        proc.start()
    pair = [ms for _, ms in sorted(queue.get() for _ in procs)]
    for proc in procs:
        proc.join()
    print(f"{args.scenario}, {args.steps} random-maneuver steps per env")
    print(f"  one env alone:        {alone:.2f} ms per step")
    print(f"  two envs at once:     {pair[0]:.2f} / {pair[1]:.2f} ms per step")
    if args.plain_road:
        plain = env_step_ms(args.scenario, args.steps, plain=True)
        print(f"  one env, plain road:  {plain:.2f} ms per step (highway-env's own road code)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
