"""The prediction shield over an SB3 baseline (``sb3_ppo_plan`` + the shield, evaluation only).

An SB3 checkpoint has no predictor, so the shield checks the SVs' constant-velocity futures
(``predictions=cv``; its other settings as shipped, or as ``--options`` give them): the
model proposes a maneuver, the shield vets it, and the checkpoint's own check (for
``sb3_ppo_plan``) tracks the maneuver sent.

Usage: ``python scripts/experiments/sb3_shield.py CKPT.zip --scenario S [--options
horizon_s=2.0,...] [--episodes 100] [--seed 900000] [--out OUT.json]``
"""

from __future__ import annotations

import argparse

import numpy as np

from intent_decision.evaluation.evaluate import evaluate
from intent_decision.evaluation.metrics import format_summary
from intent_decision.learning.baselines import SB3Policy
from intent_decision.models.agent import fit_rows
from intent_decision.planning.shield import PredictionShield
from intent_decision.planning.shield_config import parse_shield_options
from intent_decision.scenarios import get_scenario, scenario_names
from intent_decision.seeding import check_validation_seeds


class ShieldedBaseline:
    """An :class:`SB3Policy` with the :class:`PredictionShield` on constant velocity."""

    def __init__(self, inner: SB3Policy, scenario: str, options: str = "") -> None:
        config = parse_shield_options(["predictions=cv", *filter(None, options.split(","))])
        if config.predictions != "cv":
            raise ValueError("an SB3 baseline has no predictor: the shield needs predictions=cv")
        self.inner = inner
        self.shield = PredictionShield(scenario, config)
        self.n_svs = int(get_scenario(scenario).n_svs)
        self.name = f"{inner.name}_shield"

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)
        self.shield.reset()

    def act(self, table: np.ndarray) -> int:
        proposal = self.inner.propose(table)
        action = self.shield.choose(fit_rows(table, self.n_svs), None, proposal)
        self.inner.applied(action)
        return action


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="an SB3 .zip (with its .json sidecar)")
    parser.add_argument("--scenario", required=True, choices=scenario_names())
    parser.add_argument("--options", default="", help="ShieldConfig key=value,... (see evaluate)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=900000, help="first validation seed")
    parser.add_argument("--out", default=None, help="report JSON (and .md beside it)")
    args = parser.parse_args()
    check_validation_seeds(args.seed, args.episodes)
    try:
        inner = SB3Policy.from_checkpoint(args.checkpoint, args.scenario)
        policy = ShieldedBaseline(inner, args.scenario, args.options)
    except (OSError, ValueError) as err:
        parser.error(str(err))
    report = evaluate(args.scenario, policy, episodes=args.episodes, seed=args.seed, out=args.out)
    print(format_summary(report["summary"]))


if __name__ == "__main__":
    main()
