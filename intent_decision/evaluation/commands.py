"""``evaluate`` and ``render`` sub-commands of ``intent-decision``."""

from __future__ import annotations

import argparse
import json

import numpy as np

from intent_decision.cli_args import Command, add_commands
from intent_decision.scenarios import scenario_names

_POLICY_HELP = (
    "policy to run: 'random', 'idle', 'gap' (a gap-acceptance rule, intersections only), "
    "'lookahead' / 'lookahead_cv' (the privileged simulator-copy lookahead; options "
    "'lookahead:horizon=10,svs=cv,candidates=FASTER+IDLE'), a .pt checkpoint of our "
    "method, 'shield:CKPT.pt[,horizon_s=3.2,margin=0.5,predictions=both]' (the checkpoint "
    "with the prediction shield, row ours_shield) or an SB3 .zip baseline"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` and ``render`` to the CLI."""
    add_commands(subparsers, EVALUATE, RENDER)


def _add_episode_source(p: argparse.ArgumentParser) -> None:
    """``--scenario`` and ``--policy``: what runs the episodes (evaluate, render)."""
    p.add_argument("--scenario", required=True, choices=scenario_names(True), help="scenario")
    p.add_argument("--policy", required=True, help=_POLICY_HELP)


def _evaluate_arguments(p: argparse.ArgumentParser) -> None:
    _add_episode_source(p)
    p.add_argument("--episodes", type=int, default=100, help="number of episodes")
    p.add_argument("--seed", type=int, default=10000, help="seed of the first episode")
    p.add_argument("--out", default=None, help="result JSON path, e.g. results/x.json")
    p.add_argument("--method", default=None, help="name in the table row (default: policy)")
    p.add_argument(
        "--prediction-error",
        action="store_true",
        help=(
            "also score the predictor (our .pt checkpoints): ADE/FDE [m] of its decoded "
            "futures against what each SV then did, beside a constant-velocity reference"
        ),
    )
    p.add_argument(
        "--predictor",
        default=None,
        metavar="CKPT",
        help=(
            "score this .pt checkpoint's predictor instead, on the traffic POLICY drives "
            "(e.g. --policy idle: several predictors on the same episodes); implies "
            "--prediction-error"
        ),
    )
    p.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help=(
            "change a scenario field for this evaluation (repeatable), e.g. the traffic "
            "perturbations of the robustness checks: idm_scale=0.8 (the SVs' IDM "
            "accelerations, jam distance and headway x0.8), regulation_period_scale=1.2 "
            "(the intersections' right-of-way rule every 1.2x its period); recorded in "
            "the report's overrides"
        ),
    )
    _add_backend(p)
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _render_arguments(p: argparse.ArgumentParser) -> None:
    _add_episode_source(p)
    p.add_argument("--seed", type=int, default=10000, help="episode seed")
    p.add_argument("--out", default="episode.gif", help="output .gif or .mp4")
    p.add_argument("--max-steps", type=int, default=None, help="stop after N decisions")
    p.add_argument(
        "--no-predictions",
        action="store_true",
        help="do not draw our predictor's decoded trajectories (drawn by default for .pt)",
    )
    p.add_argument(
        "--predictor",
        default=None,
        metavar="CKPT",
        help=(
            "draw this .pt checkpoint's predicted trajectories instead of the policy's own, "
            "on the episode POLICY drives (any policy, e.g. idle)"
        ),
    )
    _add_backend(p)


def _add_backend(parser: argparse.ArgumentParser) -> None:
    from intent_decision.models.config import BACKENDS

    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default=None,
        help=(
            "inference backend of a .pt checkpoint: numpy (fused weights, ~2.5x faster per "
            "decision) or torch (the traced training graphs); the decisions agree. "
            "Default: the checkpoint's (numpy)"
        ),
    )


def scenario_overrides(items: list[str]) -> dict[str, float | int]:
    """``["field=value", ...]`` -> the numeric :class:`~intent_decision.scenarios.config.
    ScenarioConfig` fields they set. :raises ValueError: an unknown or non-numeric field,
    or a value that is not a number (one line)."""
    import dataclasses

    from intent_decision.scenarios.config import ScenarioConfig

    numeric = {
        f.name: int if f.type in ("int", int) else float
        for f in dataclasses.fields(ScenarioConfig)
        if f.type in ("float", "int", float, int)
    }
    out: dict[str, float | int] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in numeric:
            raise ValueError(
                f"--override {item!r}: use FIELD=VALUE with a numeric scenario field "
                f"({', '.join(sorted(numeric))})"
            )
        try:
            out[key] = numeric[key](value)
        except ValueError:
            raise ValueError(f"--override {key}: not a number: {value!r}") from None
    return out


def _evaluate(args: argparse.Namespace) -> int:
    from intent_decision.evaluation.evaluate import evaluate
    from intent_decision.evaluation.metrics import format_summary
    from intent_decision.evaluation.prediction import format_prediction

    report = evaluate(
        args.scenario,
        args.policy,
        episodes=args.episodes,
        seed=args.seed,
        progress=not args.no_progress,
        out=args.out,
        method=args.method,
        prediction_error=args.prediction_error,
        predictor=args.predictor,
        backend=args.backend,
        **scenario_overrides(args.override),
    )
    print(
        f"{args.scenario}, seeds {args.seed}..{args.seed + args.episodes - 1}: "
        + format_summary(report["summary"])
    )
    if "prediction" in report:
        print(format_prediction(report["prediction"]))
    if args.out:
        print(f"report: {args.out}")
    print(report["table_row"])
    return 0


def _render(args: argparse.Namespace) -> int:
    from intent_decision.evaluation.policy_specs import load_policy
    from intent_decision.evaluation.render import render_episode
    from intent_decision.seeding import check_eval_seeds

    check_eval_seeds(args.seed, 1)
    policy = load_policy(args.policy, args.scenario, args.backend)
    predictor = None
    if args.predictor is not None:
        if args.no_predictions:
            raise ValueError("--predictor and --no-predictions exclude each other")
        from intent_decision.models.agent import IntentAgent

        predictor = IntentAgent.load(args.predictor, args.scenario, args.backend)
    recorder = None if args.no_predictions else PredictionRecorder.wrap(policy, predictor)
    if recorder is not None:
        policy = recorder
    result = render_episode(
        args.scenario,
        policy,
        args.seed,
        args.out,
        max_steps=args.max_steps,
        predicted=recorder and recorder.predicted,
    )
    print(json.dumps(result))
    return 0


class PredictionRecorder:
    """Wraps a policy to expose decoded SV trajectories to the renderer.

    Without ``predictor`` the wrapped policy (ours) decodes at inference (display only:
    its actions are unchanged); with ``predictor`` (an
    :class:`~intent_decision.models.agent.IntentAgent`) that agent predicts from its own
    trajectory buffer beside any policy. After each decision :meth:`predicted` returns
    the predicted future (x, y) over [t+1, t+H] of every SV present in the table.
    """

    def __init__(self, policy, predictor=None) -> None:
        from intent_decision.features.trajectory_buffer import TrajectoryBuffer

        self.policy = policy
        self.name = policy.name
        self._present = None
        self._trajectories = None
        if predictor is None:
            self.agent, self._buffer = policy.agent, None
            policy.decode_at_inference = True
        else:
            if not predictor.use_intentions:
                raise ValueError("--predictor: this checkpoint has no predictor (PPO ablation)")
            self.agent, self._buffer = predictor, TrajectoryBuffer(predictor.horizon)

    @classmethod
    def wrap(cls, policy, predictor=None):
        """A recorder around ``policy``, or ``None`` for a policy without a predictor
        when no ``predictor`` is given."""
        from intent_decision.planning.pipeline import IntentAgentPolicy

        if predictor is not None:
            return cls(policy, predictor)
        if isinstance(policy, IntentAgentPolicy) and policy.agent.use_intentions:
            return cls(policy)
        return None

    def reset(self, seed=None) -> None:
        self._present = self._trajectories = None
        if self._buffer is not None:
            self._buffer.reset()
        self.policy.reset(seed)

    def act(self, table) -> int:
        from intent_decision.evaluation.prediction import decode_next
        from intent_decision.features.vehicle_table import PRESENCE

        action = self.policy.act(table)
        rows = np.asarray(table)[1 : 1 + self.agent.n_svs]
        self._present = rows[:, PRESENCE] > 0.5
        if self._buffer is None:
            self._trajectories = self.policy.last_trajectories
        else:
            self._trajectories = decode_next(self.agent, self._buffer, table)
        return action

    def predicted(self, env, step) -> list:
        if self._trajectories is None or self._present is None:
            return []
        return [t for t, ok in zip(self._trajectories, self._present, strict=False) if ok]


EVALUATE = Command(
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
    arguments=_evaluate_arguments,
    run=_evaluate,
    show_defaults=True,
)
RENDER = Command(
    "render",
    help="render one episode to a GIF (trajectories coloured by speed, as Fig. 3)",
    description=(
        "Run one episode of SCENARIO with POLICY from SEED and write an animation: "
        "ego green, SVs blue, trajectories coloured purple (slow) to yellow (fast). "
        "GIF, or MP4 where imageio-ffmpeg is installed (else .mp4 becomes .gif)."
    ),
    arguments=_render_arguments,
    run=_render,
    show_defaults=True,
)
