"""Per-decision latency of the interactive planner (8 SVs, one CPU thread).

One decision is :meth:`~intent_decision.planning.interactive.InteractivePlanner.choose`
on a vehicle table: the SVs' route belief, the ego's maneuver sequences, the SVs' reactive
rollouts against each of them (in every world the configuration keeps) and the
collision test at every simulation frame. The tables are those of real episodes of the
scenario (the planner with the default configuration driving, proposer IDLE, validation
seeds 900000..), replayed in order, each planner reset at every episode start; the
configurations take turns in blocks of 50 decisions after 100 warm-up decisions each.
Target: p99 <= 20 ms (the decision period is 200 ms).

Usage: ``python bench/bench_interactive.py [--scenario intersection_v1] [--decisions 1000]
[--compare key=value,key=value ...]`` (each ``--compare`` entry is one more
configuration: :class:`~intent_decision.planning.interactive.InteractiveConfig` fields set
on the scenario's configuration, as in an ``interactive:`` policy spec).
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _blocks import alternating_blocks, episode_tables

from intent_decision.evaluation.policy_specs import parse_interactive_spec
from intent_decision.maneuvers import IDLE
from intent_decision.planning.interactive import InteractiveConfig, InteractivePlanner
from intent_decision.scenarios import scenario_names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="intersection_v1", choices=scenario_names())
    parser.add_argument("--decisions", type=int, default=1000)
    parser.add_argument(
        "--compare", nargs="*", default=[], help="more configurations: key=value,key=value"
    )
    args = parser.parse_args(argv)
    if args.decisions < 1:
        parser.error(f"--decisions must be >= 1, got {args.decisions}")
    configs = {"default": InteractiveConfig.for_scenario(args.scenario)}
    for options in args.compare:
        try:
            configs[options] = parse_interactive_spec(f"interactive:x,{options}", args.scenario)[1]
        except ValueError as exc:
            parser.error(str(exc))
    driver = InteractivePlanner(args.scenario)
    tables = episode_tables(
        args.scenario,
        lambda env, seed: driver.reset(),
        lambda table: driver.choose(table, IDLE),
        max(100, args.decisions // 2),
    )
    planners = {name: InteractivePlanner(args.scenario, cfg) for name, cfg in configs.items()}
    deciders = {
        name: (p.reset, functools.partial(p.choose, proposal=IDLE)) for name, p in planners.items()
    }
    lat = alternating_blocks(deciders, tables, args.decisions)
    print(
        f"{args.scenario}: {args.decisions} decisions per configuration "
        f"({len(tables)} episode tables), one thread"
    )
    for name, v in lat.items():
        print(
            f"  {name:40s} median {np.median(v):6.2f} ms  p99 {np.percentile(v, 99):6.2f} ms  "
            f"max {v.max():6.2f} ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
