"""Score shield settings on validation episodes (never the Table II evaluation seeds).

For each OPTIONS string (``key=value,...`` of ``ShieldConfig``; ``-`` for the defaults),
evaluates ``shield:checkpoints/<scenario>/ours_seed<K>.pt,<options>`` on EPISODES
episodes from seed 900000 and prints the Table II row and the outcome counts; the tables
in docs/planning.md come from it.

Usage: ``python scripts/tune_shield.py SCENARIO EPISODES OPTIONS... [--seed K]``, e.g.
``python scripts/tune_shield.py intersection_v0 50 - horizon_s=2.0 predictions=cv``
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

from intent_decision.evaluation.evaluate import evaluate
from intent_decision.scenarios import scenario_names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", choices=scenario_names())
    parser.add_argument("episodes", type=int)
    parser.add_argument("options", nargs="+", help="key=value,... or - (defaults)")
    parser.add_argument("--seed", type=int, default=1, help="training seed of the checkpoint")
    args = parser.parse_args(argv)
    ckpt = f"checkpoints/{args.scenario}/ours_seed{args.seed}.pt"
    for options in args.options:
        spec = f"shield:{ckpt}" + ("" if options == "-" else f",{options}")
        started = time.perf_counter()
        report = evaluate(args.scenario, spec, episodes=args.episodes, seed=900000, progress=False)
        outcomes = Counter(e["outcome"] for e in report["episodes"])
        print(
            f"{args.scenario} {options} {report['table_row']} {dict(outcomes)} "
            f"{time.perf_counter() - started:.0f} s",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
