"""``evaluate`` and ``render`` sub-commands of ``intent-decision``."""

from __future__ import annotations

import argparse
import json

from intent_decision.scenarios import scenario_names

_POLICY_HELP = (
    "policy to run: 'random', 'idle', a .pt checkpoint of our method or an SB3 .zip baseline"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` and ``render`` to the CLI."""
    ev = subparsers.add_parser(
        "evaluate",
        help="score a policy on a scenario (success rate, efficiency, safety)",
        description=(
            "Run EPISODES evaluation episodes of SCENARIO seeded SEED, SEED+1, ... (seeds "
            "must stay below 1,000,000, the training range starts there) and report the "
            "paper's Table II metrics with 95% confidence intervals: success rate and "
            "safety (Wilson), efficiency (t_max - t)/(t_max - t_min) over successes "
            "(Student t). Same seeds and policy give identical numbers. Writes the JSON "
            "to --out and a markdown Table II row next to it (.md)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ev.add_argument("--scenario", required=True, choices=scenario_names(), help="scenario")
    ev.add_argument("--policy", required=True, help=_POLICY_HELP)
    ev.add_argument("--episodes", type=int, default=100, help="number of episodes")
    ev.add_argument("--seed", type=int, default=10000, help="seed of the first episode")
    ev.add_argument("--out", default=None, help="result JSON path, e.g. results/x.json")
    ev.add_argument("--method", default=None, help="name in the table row (default: policy)")
    ev.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    ev.set_defaults(func=_evaluate)

    rd = subparsers.add_parser(
        "render",
        help="render one episode to a GIF (trajectories coloured by speed, as Fig. 3)",
        description=(
            "Run one episode of SCENARIO with POLICY from SEED and write an animation: "
            "ego green, SVs blue, trajectories coloured purple (slow) to yellow (fast). "
            "GIF, or MP4 where imageio-ffmpeg is installed (else .mp4 becomes .gif)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    rd.add_argument("--scenario", required=True, choices=scenario_names(), help="scenario")
    rd.add_argument("--policy", required=True, help=_POLICY_HELP)
    rd.add_argument("--seed", type=int, default=10000, help="episode seed")
    rd.add_argument("--out", default="episode.gif", help="output .gif or .mp4")
    rd.add_argument("--max-steps", type=int, default=None, help="stop after N decisions")
    rd.set_defaults(func=_render)


def _evaluate(args: argparse.Namespace) -> int:
    from intent_decision.evaluation.evaluate import evaluate

    report = evaluate(
        args.scenario,
        args.policy,
        episodes=args.episodes,
        seed=args.seed,
        progress=not args.no_progress,
        out=args.out,
        method=args.method,
    )
    print(json.dumps(report["summary"], indent=2))
    print(report["table_row"])
    return 0


def _render(args: argparse.Namespace) -> int:
    from intent_decision.evaluation.render import render_episode
    from intent_decision.seeding import check_eval_seeds

    check_eval_seeds(args.seed, 1)
    result = render_episode(
        args.scenario, args.policy, args.seed, args.out, max_steps=args.max_steps
    )
    print(json.dumps(result))
    return 0
