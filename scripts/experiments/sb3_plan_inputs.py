"""Does SB3 PPO read the candidates' check better from fewer inputs? (``sb3_ppo_plan``)

``sb3_ppo_plan`` gives SB3's MLP the state matrix with the check in five more columns of
the ego's row: 108 flat inputs, 5 of them the check. This trains SB3 PPO with
``sb3_ppo_plan``'s settings (Table I, ``config/baselines.yaml``) and budget on a slice of
that observation, then evaluates the final model on validation episodes:

* ``full``: the whole ``(1 + N, 12)`` observation (``observation: state_check``);
* ``ego``: the ego's row alone (12 values: its own state and the check;
  ``observation: ego_check``, ``sb3_ppo_plan``'s default);
* ``check``: the five values of the check alone.

If the MLP fails to find the check among the SV rows, ``ego`` and ``check`` learn to use it
where ``full`` does not.

Usage: ``python scripts/experiments/sb3_plan_inputs.py --scenario intersection_v0
--inputs ego --seed 1 [--timesteps N] [--episodes 100] [--eval-seed 900000]``; the run
goes to ``runs/experiments/sb3_plan_inputs/<scenario>/<inputs>_s<seed>/`` and the report
to ``results/experiments/sb3_plan_inputs/<scenario>_<inputs>_s<seed>.json`` (and ``.md``);
with ``--timesteps`` the name ends in ``_<N>steps``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

from intent_decision.evaluation.evaluate import evaluate
from intent_decision.evaluation.metrics import format_summary
from intent_decision.learning import baselines
from intent_decision.scenarios import scenario_names
from intent_decision.seeding import check_validation_seeds

METHOD = "sb3_ppo_plan"
#: ``--inputs`` -> the model's observation (``baselines.OBSERVATIONS``); ``check`` keeps the
#: last five columns of ``ego_check``.
OBSERVATION = {"full": "state_check", "ego": "ego_check", "check": "ego_check"}
N_STATE = baselines.N_STATE_COLUMNS


class CheckOnly(gym.ObservationWrapper):
    """``ego_check``'s ``(1, 12)`` observation -> the check alone, ``(1, 5)``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(
            -1.0, 1.0, shape=(1, baselines.N_PLAN_COLUMNS), dtype=np.float32
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return observation[:, N_STATE:]


class CheckOnlyModel:
    """A model trained on :class:`CheckOnly` observations, acting on ``ego_check`` ones
    (so :class:`~intent_decision.learning.baselines.SB3Policy` builds and tracks the check)."""

    def __init__(self, model) -> None:
        self.model = model

    def predict(self, observation: np.ndarray, deterministic: bool = True):
        return self.model.predict(observation[:, N_STATE:], deterministic=deterministic)


def train(scenario: str, inputs: str, steps: int, seed: int, run_dir: Path) -> Path:
    """Train the run; ``check`` puts :class:`CheckOnly` after the training envs'
    ``ego_check`` wrapper (DummyVecEnv: the envs are built in this process)."""
    config = {"observation": OBSERVATION[inputs]}
    wrapper = baselines.observation_wrapper
    if inputs == "check":

        def check_only(observation: str, scenario: str):
            inner = wrapper(observation, scenario)
            return lambda env: CheckOnly(inner(env))

        baselines.observation_wrapper = check_only
    try:
        return baselines.train_baseline(
            METHOD, scenario, steps, seed, run_dir, config=config, tensorboard=False
        )
    finally:
        baselines.observation_wrapper = wrapper


def load(path: Path, scenario: str, inputs: str):
    """The trained model as a policy of ``evaluate``."""
    if inputs != "check":
        return baselines.SB3Policy.from_checkpoint(path, scenario)
    from stable_baselines3 import PPO

    model = CheckOnlyModel(PPO.load(path, device="cpu"))
    return baselines.SB3Policy(model, scenario, METHOD, observation="ego_check")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", required=True, choices=scenario_names())
    parser.add_argument("--inputs", required=True, choices=list(OBSERVATION))
    parser.add_argument("--seed", type=int, default=1, help="training run seed")
    parser.add_argument(
        "--timesteps", type=int, default=None, help="default: the scenario's Table II budget"
    )
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--eval-seed", type=int, default=900000, help="first validation seed")
    args = parser.parse_args()
    check_validation_seeds(args.eval_seed, args.episodes)
    config = baselines.load_yaml()
    steps = args.timesteps or int(config["reproduce"]["timesteps"][args.scenario])
    name = f"{args.inputs}_s{args.seed}" + (f"_{steps}steps" if args.timesteps else "")
    run_dir = Path("runs/experiments/sb3_plan_inputs") / args.scenario / name
    out = Path("results/experiments/sb3_plan_inputs") / f"{args.scenario}_{name}.json"

    path = train(args.scenario, args.inputs, steps, args.seed, run_dir)
    policy = load(path, args.scenario, args.inputs)
    report = evaluate(
        args.scenario,
        policy,
        episodes=args.episodes,
        seed=args.eval_seed,
        out=out,
        method=f"{METHOD}[{args.inputs}]",
    )
    print(format_summary(report["summary"]))


if __name__ == "__main__":
    main()
