"""Stable-Baselines3 baselines of Table II: DQN, A2C and PPO trained on the same scenarios.

Each baseline trains on exactly the environment our method trains on
(:func:`intent_decision.scenarios.make_env`), seeing what its method observes
(:mod:`~intent_decision.learning.sb3_observations`: the paper's state matrix ``S_t``,
with the candidates' check for ``sb3_ppo_plan``). Hyperparameters come from
``config/baselines.yaml`` (Table I of the paper plus documented choices, see that file):
:func:`load_method_params`, :func:`read_overrides`.

Training episodes are reset with seeds from :class:`intent_decision.seeding.TrainingSeeds`
(:class:`TrainingSeedReset`), so no training episode ever uses an evaluation seed.

A run directory holds (same layout as our learner's, see :mod:`intent_decision.learning`):

* ``final.zip``: the SB3 model; ``final.json``: its sidecar (method, scenario, n_svs, obs
  shape, config, seed, timesteps, wall time, outcome counts);
* ``config.yaml``: method, scenario, budget, seed and the SB3 parameters;
* ``metrics.csv`` and ``tb/``, written by the learner's
  :class:`~intent_decision.learning.MetricsLogger` (same columns): ``charts/*`` episode
  means since the previous row, ``charts/sps``, and SB3's losses mapped to ``losses/*``;
  one row per rollout (A2C/PPO) or per 2048 env steps (DQN).

The trained model acts through :class:`~intent_decision.learning.sb3_policy.SB3Policy`
and :func:`~intent_decision.learning.sb3_policy.load_baseline`
(:mod:`~intent_decision.learning.sb3_policy`). This module also gives the names of those
two modules (``baselines.SB3Policy``, ``baselines.PlanInput``, ...), the one import of
the baselines' callers.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

from intent_decision.features.state_matrix import N_STATE_COLUMNS  # noqa: F401 (re-exported)
from intent_decision.learning.sb3_observations import (  # noqa: F401 (re-exported)
    ALGORITHMS,
    METHODS,
    N_PLAN_COLUMNS,
    OBSERVATIONS,
    PLAN_METHODS,
    PlanInput,
    PlanObservation,
    StateMatrixObservation,
    algorithm_class,
    check_observation,
    expected_obs_shape,
    observation_wrapper,
)
from intent_decision.learning.sb3_policy import (  # noqa: F401 (re-exported)
    BaselineCheckpointMismatchError,
    LoadedBaseline,
    SB3Policy,
    load_baseline,
    sidecar_observation,
)
from intent_decision.seeding import TrainingSeeds

#: Keys of a method section consumed by the harness, not passed to the SB3 constructor.
HARNESS_KEYS: tuple[str, ...] = ("n_envs", "vec_env", "net_arch", "reward", "observation")
#: Sections of the YAML file that are not methods.
NON_METHOD_SECTIONS: tuple[str, ...] = ("common", "reproduce")
#: File name of a baseline's final checkpoint in its run directory (+ ``final.json``).
CHECKPOINT_NAME = "final.zip"
#: DQN has no rollouts: one metrics row per this many env steps (= a PPO rollout).
OFF_POLICY_LOG_EVERY = 2048


def default_config_path() -> Path:
    """``config/baselines.yaml`` of the source tree, or of the installed share directory."""
    from intent_decision.resources import package_file

    return package_file("config/baselines.yaml")


def load_yaml(path: str | Path | None = None) -> dict[str, Any]:
    """The whole ``baselines.yaml`` as a dict."""
    path = Path(path) if path is not None else default_config_path()
    with path.open() as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of method -> parameters")
    return data


def load_method_params(method: str, path: str | Path | None = None) -> dict[str, Any]:
    """The parameters of ``method`` (one of :data:`METHODS`)."""
    if method not in METHODS:
        raise ValueError(f"unknown baseline {method!r}: choose from {', '.join(METHODS)}")
    data = load_yaml(path)
    if method not in data:
        raise ValueError(f"{path or default_config_path()}: no section {method!r}")
    return dict(data[method])


def read_overrides(method: str, path: str | Path) -> dict[str, Any]:
    """A YAML mapping of ``method``'s parameters (``train --config`` for a baseline), each
    a key of its section of ``config/baselines.yaml``.

    :raises ValueError: the file is not such a mapping, or names a key the section lacks.
    """
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f"{path}: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of {method} parameters")
    known = set(load_method_params(method)) | set(HARNESS_KEYS)
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(
            f"{path}: {method} has no parameter {', '.join(map(repr, unknown))} "
            f"(its parameters: {', '.join(sorted(known))})"
        )
    return dict(data)


# --------------------------------------------------------------------------- envs


class TrainingSeedReset(gym.Wrapper):
    """Resets every episode with the next seed of a :class:`TrainingSeeds` stream.

    Any seed passed to :meth:`reset` (e.g. by SB3's ``VecEnv.seed``) is ignored: the
    stream is the only source of training seeds, all >= ``TRAIN_SEED_BASE``.
    """

    def __init__(self, env: gym.Env, run_seed: int, env_index: int) -> None:
        super().__init__(env)
        self._seeds = TrainingSeeds(run_seed, env_index)
        self.last_seed: int | None = None
        env.action_space.seed(TrainingSeeds(run_seed, env_index + 1000).next())

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.last_seed = self._seeds.next()
        return self.env.reset(seed=self.last_seed, options=options)


def make_training_env(
    scenario: str,
    run_seed: int,
    env_index: int,
    reward: dict[str, float] | None = None,
    observation: str = "state",
) -> gym.Env:
    """One training environment: scenario (with training-only ``reward`` weight
    overrides) -> ``observation`` (:func:`observation_wrapper`) -> training seeds ->
    Monitor."""
    from stable_baselines3.common.monitor import Monitor

    from intent_decision.scenarios import make_env

    env = make_env(scenario, **(reward or {}))
    env = observation_wrapper(observation, scenario)(env)
    env = TrainingSeedReset(env, run_seed, env_index)
    return Monitor(env)


class _EnvFactory:
    """Picklable env constructor (for SubprocVecEnv)."""

    def __init__(
        self,
        scenario: str,
        run_seed: int,
        env_index: int,
        reward: dict[str, float],
        observation: str = "state",
    ) -> None:
        self.scenario, self.run_seed, self.env_index = scenario, run_seed, env_index
        self.reward, self.observation = reward, observation

    def __call__(self) -> gym.Env:
        return make_training_env(
            self.scenario, self.run_seed, self.env_index, self.reward, self.observation
        )


def make_vec_env(
    scenario: str,
    run_seed: int,
    n_envs: int = 2,
    vec_env: str = "dummy",
    reward: dict[str, float] | None = None,
    observation: str = "state",
):
    """``n_envs`` training envs giving ``observation`` (:func:`observation_wrapper`) in a
    DummyVecEnv (``vec_env="dummy"``) or SubprocVecEnv."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from intent_decision.scenarios.config import check_reward_overrides

    reward = check_reward_overrides(reward or {})
    factories = [
        _EnvFactory(scenario, run_seed, i, reward, observation) for i in range(int(n_envs))
    ]
    if vec_env == "dummy":
        return DummyVecEnv(factories)
    if vec_env == "subproc":
        return SubprocVecEnv(factories, start_method="spawn")
    raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {vec_env!r}")


# --------------------------------------------------------------------------- metrics

#: SB3 logger keys -> our metric names (losses/entropy is the negated SB3 entropy loss).
SB3_LOSS_KEYS: dict[str, str] = {
    "train/policy_gradient_loss": "losses/policy",
    "train/policy_loss": "losses/policy",  # A2C
    "train/value_loss": "losses/value",
    "train/approx_kl": "losses/approx_kl",
    "train/clip_fraction": "losses/clipfrac",
    "train/loss": "losses/td",  # DQN's Huber TD loss: TensorBoard only (not a CSV column)
}


def _row_metrics(callback: Any) -> dict[str, float | None]:
    """The metrics row of a ``MetricsCallback`` now: time, episodes and their means since
    the previous row, SB3's losses (its logger's latest values) under our names."""
    step = callback.num_timesteps
    elapsed = max(time.perf_counter() - callback.t0, 1e-9)
    metrics: dict[str, float | None] = {
        "time": elapsed,
        "charts/episodes": callback.episodes,
        "charts/sps": step / elapsed,
    }
    if callback.returns:
        metrics["charts/episodic_return"] = float(np.mean(callback.returns))
        metrics["charts/episodic_length"] = float(np.mean(callback.lengths))
        metrics["charts/success_rate"] = float(np.mean(callback.succ))
    logged = callback.model.logger.name_to_value
    for key, name in SB3_LOSS_KEYS.items():
        if key in logged:
            metrics[name] = float(logged[key])
    if "train/entropy_loss" in logged:
        metrics["losses/entropy"] = -float(logged["train/entropy_loss"])
    if "rollout/exploration_rate" in logged:
        metrics["charts/epsilon"] = float(logged["rollout/exploration_rate"])
    return metrics


def _make_callback(
    run_dir: Path, total_timesteps: int, log_every: int, progress: bool, tensorboard: bool
):
    """SB3 callback writing our learner's ``metrics.csv``/TensorBoard rows + a tqdm bar.

    One row per rollout for A2C/PPO (as our learner) and one per ``log_every`` env steps
    for DQN; episode metrics are means over the episodes ended since the previous row
    (:func:`_row_metrics`).
    """
    from stable_baselines3.common.callbacks import BaseCallback

    from intent_decision.learning import MetricsLogger

    class MetricsCallback(BaseCallback):
        def _on_training_start(self) -> None:
            self.writer = MetricsLogger(run_dir, tensorboard=tensorboard)
            self.returns: list[float] = []
            self.lengths: list[float] = []
            self.succ: list[float] = []
            self.outcomes: dict[str, int] = {}
            self.episodes = 0
            self.last_row = 0
            self.t0 = time.perf_counter()
            self.bar = None
            if progress:
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total_timesteps, unit="step", dynamic_ncols=True)

        def _row(self) -> None:
            step = self.num_timesteps
            metrics = _row_metrics(self)
            self.writer.log(step, metrics)
            self.returns, self.lengths, self.succ = [], [], []
            self.last_row = step
            if self.bar is not None and self.episodes:
                self.bar.set_postfix(
                    ep=self.episodes, succ=metrics.get("charts/success_rate"), refresh=False
                )

        def _on_step(self) -> bool:
            infos = self.locals.get("infos", ())
            dones = self.locals.get("dones", np.zeros(len(infos), dtype=bool))
            for done, info in zip(dones, infos):
                if not done or "episode" not in info:
                    continue
                outcome = info.get("outcome") or "timeout"
                self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
                self.returns.append(float(info["episode"]["r"]))
                self.lengths.append(float(info["episode"]["l"]))
                self.succ.append(1.0 if outcome == "success" else 0.0)
                self.episodes += 1
            if self.bar is not None:
                self.bar.update(self.num_timesteps - self.bar.n)
            if log_every and self.num_timesteps - self.last_row >= log_every:
                self._row()
            return True

        def _on_rollout_end(self) -> None:
            if not log_every:  # on-policy: one row per rollout
                self._row()

        def _on_training_end(self) -> None:
            if self.num_timesteps > self.last_row:
                self._row()
            if self.bar is not None:
                self.bar.close()
            self.writer.close()

    return MetricsCallback()


# --------------------------------------------------------------------------- training


def build_model(method: str, scenario: str, seed: int, config: dict[str, Any]):
    """The SB3 model of ``method`` on the vectorised training envs of ``scenario``."""
    params = dict(config)
    n_envs = int(params.pop("n_envs", 2))
    vec_env = str(params.pop("vec_env", "dummy"))
    reward = dict(params.pop("reward", {}) or {})
    observation = check_observation(method, str(params.pop("observation", "state")))
    net_arch = params.pop("net_arch", None)
    policy_kwargs = dict(params.pop("policy_kwargs", {}) or {})
    if net_arch is not None:
        policy_kwargs["net_arch"] = list(net_arch)
    env = make_vec_env(
        scenario, seed, n_envs=n_envs, vec_env=vec_env, reward=reward, observation=observation
    )
    return algorithm_class(method)(
        "MlpPolicy",
        env,
        seed=int(seed),
        device="cpu",
        verbose=0,
        policy_kwargs=policy_kwargs,
        **params,
    )


def train_baseline(
    method: str,
    scenario: str,
    timesteps: int,
    seed: int,
    run_dir: str | Path,
    *,
    config: dict[str, Any] | None = None,
    config_path: str | Path | None = None,
    progress: bool = True,
    tensorboard: bool = True,
) -> Path:
    """Train one SB3 baseline and return the checkpoint ``<run_dir>/final.zip``.

    Writes ``config.yaml``, ``metrics.csv``, ``tb/``, ``final.zip`` and the sidecar
    ``final.json`` into ``run_dir``. A2C/PPO always finish their last rollout, so they may
    run up to ``n_steps * n_envs - 1`` steps more than ``timesteps`` (the sidecar says).

    :param method: one of :data:`METHODS`.
    :param timesteps: environment steps (all envs together).
    :param seed: run seed (network init + the training episode seed stream).
    :param config: parameters overriding the method's YAML section key by key.
    """
    import torch

    from intent_decision.scenarios import get_scenario

    params = load_method_params(method, config_path)
    params.update(config or {})
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # tiny MLPs: threads only contend with the simulators
    model = build_model(method, scenario, seed, params)
    (run_dir / "config.yaml").write_text(
        yaml.safe_dump(
            {
                "method": method,
                "scenario": scenario,
                "total_timesteps": int(timesteps),
                "seed": int(seed),
                **params,
            },
            sort_keys=False,
        )
    )
    log_every = OFF_POLICY_LOG_EVERY if method == "sb3_dqn" else 0
    callback = _make_callback(run_dir, int(timesteps), log_every, progress, tensorboard)
    t0 = time.perf_counter()
    try:
        # log_interval: never let SB3 dump (and clear) its logger; the callback reads it
        model.learn(total_timesteps=int(timesteps), callback=callback, log_interval=10**9)
    finally:
        model.get_env().close()
    wall = time.perf_counter() - t0
    path = run_dir / CHECKPOINT_NAME
    model.save(path)
    obs_shape = list(model.observation_space.shape)
    sidecar = {
        "method": method,
        "scenario": scenario,
        "n_svs": int(get_scenario(scenario).n_svs),
        "obs_shape": obs_shape,
        "n_actions": int(model.action_space.n),
        "config": params,
        "seed": int(seed),
        "timesteps": int(model.num_timesteps),
        "requested_timesteps": int(timesteps),
        "wall_time_s": round(wall, 3),
        "episodes": int(getattr(callback, "episodes", 0)),
        "outcomes": dict(getattr(callback, "outcomes", {})),
        "sps": round(model.num_timesteps / max(wall, 1e-9), 1),
    }
    path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
    return path
