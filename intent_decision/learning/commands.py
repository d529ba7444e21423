"""``train``, ``teach`` and ``plot`` sub-commands of ``intent-decision``.

``train --scenario S --timesteps N --seed K [--config file.yaml] [--method M]
[--run-dir DIR] [--no-intention] [--decode-at-inference] [--resume]
[--reward WEIGHT=VALUE ...] [--workers W]``: the ``joint`` methods of
:data:`~intent_decision.methods.REGISTRY` (``ours``, ``ppo_ablation`` and their variants)
run :class:`~intent_decision.learning.joint_ppo.JointPPO`, a method with a teacher
(``ours_teacher``) after its DAgger warm start
(:func:`~intent_decision.learning.teacher.warm_started`); ``sb3_dqn``,
``sb3_a2c``, ``sb3_ppo``, ``sb3_ppo_plan`` dispatch to
``intent_decision.learning.baselines.train_baseline(method, scenario, timesteps, seed,
run_dir, config)``, ``config`` the parameters of ``--config``
(:func:`~intent_decision.learning.baselines.read_overrides`) and ``--reward``.
``teach --scenario S --out PATH ...`` runs that warm start alone
(:func:`~intent_decision.learning.teacher.warm_start`).
``plot RUN_DIR... --out fig.png`` draws the learning curves of the runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from intent_decision.cli_args import Command, add_commands, check_workers
from intent_decision.methods import JOINT, SB3, TRAINED, get_method

#: The methods ``teach`` can fit a student of: our learner's, without a teacher of their own.
STUDENTS: tuple[str, ...] = tuple(
    n for n in JOINT if get_method(n).learner == "ours" and get_method(n).teacher is None
)


def default_run_dir(scenario: str, method: str, seed: int) -> Path:
    """``runs/<scenario>/<method>_s<seed>``."""
    return Path("runs") / scenario / f"{method}_s{seed}"


def parse_reward_overrides(items: list[str]) -> dict[str, float]:
    """``["w_col=-20", ...]`` -> ``{"w_col": -20.0}`` (checked against the reward fields)."""
    from intent_decision.scenarios.config import check_reward_overrides

    pairs = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--reward expects WEIGHT=VALUE, got {item!r}")
        pairs[key.strip()] = value.strip()
    return check_reward_overrides(pairs)


def _train(args: argparse.Namespace) -> int:
    method = "ppo_ablation" if args.no_intention and args.method == "ours" else args.method
    reward = parse_reward_overrides(args.reward)
    if args.no_intention and method != "ppo_ablation":
        raise ValueError("--no-intention only applies to --method ours")
    run_dir = (
        Path(args.run_dir) if args.run_dir else default_run_dir(args.scenario, method, args.seed)
    )
    if method in SB3:
        if args.resume or args.decode_at_inference:
            raise ValueError(f"--resume/--decode-at-inference do not apply to {method}")
        from intent_decision.learning.baselines import read_overrides, train_baseline

        config = read_overrides(method, args.config) if args.config else {}
        if reward:
            config["reward"] = reward
        path = train_baseline(
            method, args.scenario, args.timesteps, args.seed, run_dir, config=config or None
        )
        print(f"saved {path}")
        return 0
    from intent_decision.learning.config import load_config
    from intent_decision.learning.joint_ppo import JointPPO

    overrides = {
        **get_method(method).config,
        "scenario": args.scenario,
        "total_timesteps": args.timesteps,
        "seed": args.seed,
        "method": get_method(method).learner,
    }
    if args.decode_at_inference:
        overrides["decode_at_inference"] = True
    if reward:
        overrides["reward"] = reward
    config = load_config(args.config, overrides)
    from intent_decision.learning.teacher import warm_started
    from intent_decision.scenarios import get_scenario

    get_scenario(config.scenario)  # unknown scenario -> ValueError
    if (run_dir / "metrics.csv").exists() and not args.resume:
        raise ValueError(f"run dir {run_dir} already holds a run (use --resume or --run-dir)")
    check_workers(args.workers)
    teacher = get_method(method).teacher
    if teacher is not None and config.init_checkpoint:
        raise ValueError(f"{method} starts from its teacher's student: no init_checkpoint")
    config = warm_started(config, teacher, run_dir, config.progress_bar, args.workers)
    path = JointPPO(config, run_dir, resume=args.resume).train()
    print(f"saved {path}")
    return 0


def _teach(args: argparse.Namespace) -> int:
    from intent_decision.learning.config import load_config
    from intent_decision.learning.teacher import TeacherConfig, warm_start
    from intent_decision.scenarios import get_scenario

    method = get_method(args.method)
    config = load_config(
        args.config,
        {**method.config, "scenario": args.scenario, "seed": args.seed, "method": method.learner},
    )
    get_scenario(config.scenario)  # unknown scenario -> ValueError
    teach = TeacherConfig(
        teacher=args.teacher,
        rounds=args.rounds,
        episodes_per_round=args.episodes,
        class_weight_power=args.class_weight_power,
    )
    check_workers(args.workers)
    path = warm_start(config, teach, args.out, progress=not args.no_progress, workers=args.workers)
    print(f"saved {path} (train from it with init_checkpoint: {path})")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from intent_decision.learning.plot import plot_runs
    from intent_decision.scenarios import get_scenario

    step_s = None
    if args.scenario is not None:  # unknown scenario -> ValueError
        step_s = 1.0 / get_scenario(args.scenario).policy_frequency  # [s] per env step
    out = plot_runs(args.run_dirs, args.out, window=args.window, title=args.title, step_s=step_s)
    print(f"wrote {out}")
    return 0


def register(subparsers) -> None:
    """Add ``train``, ``teach`` and ``plot``."""
    add_commands(subparsers, TRAIN, TEACH, PLOT)


def _train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario name, e.g. straight_road")
    p.add_argument("--timesteps", type=int, required=True, help="environment steps to train")
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument(
        "--config",
        default=None,
        help="YAML file of JointPPOConfig fields; for an SB3 method, of parameters of its "
        "section of config/baselines.yaml (e.g. 'observation: state_check')",
    )
    p.add_argument("--method", default="ours", choices=TRAINED, help="default: ours")
    p.add_argument("--run-dir", default=None, help="default: runs/<scenario>/<method>_s<seed>")
    p.add_argument(
        "--no-intention",
        action="store_true",
        help="the PPO ablation (same as --method ppo_ablation)",
    )
    p.add_argument(
        "--decode-at-inference",
        action="store_true",
        help="checkpoint's policy also decodes trajectories at inference (display)",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue from run-dir/checkpoints/latest.pt"
    )
    p.add_argument(
        "--reward",
        action="append",
        default=[],
        metavar="WEIGHT=VALUE",
        help="training-only override of a scenario reward weight, e.g. --reward w_col=-20 "
        "(repeatable; w_rel, w_right, w_col, col_speed_gain, w_lc, w_speed, w_overspeed, "
        "w_offroad, w_timeout). Evaluation metrics do not use the reward.",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes collecting the teacher's episodes of a method with a teacher "
        "(ours_teacher; default 1)",
    )


def _teach_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario name, e.g. intersection_v0")
    p.add_argument(
        "--method",
        choices=STUDENTS,
        default="ours",
        help="the student: ours (S_t and the intentions) or ours_plan (also each "
        "maneuver's predicted time to collision); train it on with the same --method",
    )
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    p.add_argument("--config", default=None, help="YAML file of JointPPOConfig fields")
    p.add_argument("--out", required=True, help="checkpoint to write, e.g. runs/teach.pt")
    p.add_argument("--teacher", default="lookahead", help="teacher policy spec")
    p.add_argument("--rounds", type=int, default=4, help="DAgger rounds (default 4)")
    p.add_argument(
        "--episodes", type=int, default=40, help="training episodes per round (default 40)"
    )
    p.add_argument(
        "--class-weight-power",
        type=float,
        default=0.5,
        help="label weights (1/frequency)**power (default 0.5)",
    )
    p.add_argument(
        "--workers", type=int, default=1, help="processes collecting episodes (default 1)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _plot_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dirs", nargs="+", help="run directories (each with metrics.csv)")
    p.add_argument("--out", required=True, help="output image, e.g. fig.png")
    p.add_argument("--window", type=int, default=21, help="Savitzky-Golay window (default 21)")
    p.add_argument("--title", default=None, help="figure title")
    p.add_argument(
        "--scenario",
        default=None,
        help="the runs' scenario: adds an axis of simulated time (steps / policy frequency)",
    )


TRAIN = Command(
    "train",
    help="train our method (joint spectrum attention + PPO), its ablation or an SB3 baseline",
    description="Train on a scenario; writes metrics.csv, tb/, checkpoints/ and final.pt "
    "(SB3: final.zip) into the run dir.",
    arguments=_train_arguments,
    run=_train,
)
TEACH = Command(
    "teach",
    help="teacher warm start of ours_teacher: DAgger from the lookahead",
    description="Collect training episodes driven by the lookahead teacher and then "
    "more and more by the student, label every decision with the teacher's maneuver "
    "and fit our model to them (predictor by L_pred, actor by weighted cross-entropy, "
    "critic by the returns); writes a checkpoint that `train` starts from with "
    "init_checkpoint: PATH in its --config.",
    arguments=_teach_arguments,
    run=_teach,
)
PLOT = Command(
    "plot",
    help="learning curves (return, success rate) of run dirs",
    description=(
        "Savitzky-Golay smoothed episodic return and success rate vs env steps "
        "(and simulated time with --scenario)."
    ),
    arguments=_plot_arguments,
    run=_plot,
)
