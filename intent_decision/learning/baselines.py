"""Stable-Baselines3 baselines of Table II: DQN, A2C and PPO on the same scenarios.

Each baseline trains on exactly the environment our method trains on
(:func:`intent_decision.scenarios.make_env`), with the vehicle-table observation turned into
the paper's state matrix ``S_t`` by :class:`StateMatrixObservation` (shape ``(1 + N, 7)``,
here ``(9, 7)``, kept 2-D; SB3's ``MlpPolicy`` flattens it with its ``FlattenExtractor``, so
the MLP sees the 63 numbers). Hyperparameters come from ``config/baselines.yaml``
(Table I of the paper plus documented choices, see that file).

``sb3_ppo_plan`` (beyond the paper) is SB3 PPO given what ``ppo_ablation_plan``'s policy
reads besides the state matrix: the candidates' check
(:meth:`~intent_decision.planning.shield.PredictionShield.clearances` on the SVs'
constant-velocity futures, tracked over the episode with the maneuvers applied), appended
to the ego's row of ``S_t`` as five more columns (:class:`PlanInput`). The harness key
``observation`` (:data:`OBSERVATIONS`) says what the model sees: ``ego_check``, the
default of ``sb3_ppo_plan``, is the ego's row with the check, ``(1, 7 + 5)``; ``state_check``
the whole state matrix with the check on the ego's row and zeros on the SV rows,
``(1 + N, 7 + 5)``; ``state`` (the other baselines) the state matrix alone.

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

:class:`SB3Policy` wraps a saved model in the :class:`intent_decision.policies.Policy`
protocol; :meth:`SB3Policy.from_checkpoint` refuses a model trained on another scenario or
observation shape. :func:`load_baseline` is the user-facing loader: the model plus the
wrapper that turns a scenario env's observations into its state matrices.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import yaml

from intent_decision.features.state_matrix import (
    N_STATE_COLUMNS,
    StateMatrixConfig,
    state_matrix,
)
from intent_decision.features.vehicle_table import N_COLUMNS as N_TABLE_COLUMNS
from intent_decision.methods import REGISTRY, SB3

# our checkpoints' mismatch error, so callers catch one exception for both kinds
from intent_decision.models.checkpoint import CheckpointMismatchError as _MismatchBase
from intent_decision.seeding import TrainingSeeds

#: Methods implemented here (the ``sb3`` family of :data:`~intent_decision.methods.REGISTRY`).
METHODS: tuple[str, ...] = SB3
#: The SB3 algorithm of each method.
ALGORITHMS: dict[str, str] = {name: REGISTRY[name].algorithm for name in SB3}
#: Keys of a method section consumed by the harness, not passed to the SB3 constructor.
HARNESS_KEYS: tuple[str, ...] = ("n_envs", "vec_env", "net_arch", "reward", "observation")
#: Sections of the YAML file that are not methods.
NON_METHOD_SECTIONS: tuple[str, ...] = ("common", "reproduce")
#: Methods whose model also reads the candidates' check (:class:`PlanInput`).
PLAN_METHODS: tuple[str, ...] = tuple(name for name in SB3 if REGISTRY[name].plan_check)
#: What a baseline's model observes (harness key ``observation``): the state matrix
#: ``(1 + N, 7)``; the state matrix with the check on the ego's row ``(1 + N, 7 + 5)``; the
#: ego's row with the check ``(1, 7 + 5)``. The last two are for :data:`PLAN_METHODS` only.
OBSERVATIONS: tuple[str, ...] = ("state", "state_check", "ego_check")
#: Columns the check adds to the state matrix (one per maneuver).
N_PLAN_COLUMNS = 5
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


def load_config(method: str, path: str | Path | None = None) -> dict[str, Any]:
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
    known = set(load_config(method)) | set(HARNESS_KEYS)
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(
            f"{path}: {method} has no parameter {', '.join(map(repr, unknown))} "
            f"(its parameters: {', '.join(sorted(known))})"
        )
    return dict(data)


# --------------------------------------------------------------------------- wrappers


def _state_matrix_config(scenario: str) -> StateMatrixConfig:
    """The scenario's :class:`StateMatrixConfig` (``ScenarioConfig.state_matrix``)."""
    from intent_decision.scenarios import get_scenario

    return get_scenario(scenario).state_matrix


class StateMatrixObservation(gym.ObservationWrapper):
    """Vehicle table ``(1 + N, 8)`` -> normalised state matrix ``(1 + N, 7)`` in [-1, 1].

    The same :func:`~intent_decision.features.state_matrix.state_matrix` transform, with
    the same scenario config, as :meth:`SB3Policy.act` applies at evaluation time.
    """

    def __init__(self, env: gym.Env, config: StateMatrixConfig) -> None:
        super().__init__(env)
        self.config = config
        rows = env.observation_space.shape[0]
        self.observation_space = gym.spaces.Box(
            -1.0, 1.0, shape=(rows, N_STATE_COLUMNS), dtype=np.float32
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return state_matrix(observation, self.config)


class PlanInput:
    """The candidates' check as a baseline's input (``sb3_ppo_plan``), over one episode.

    The check of ``ppo_ablation_plan``
    (:func:`~intent_decision.planning.shield.plan_checker` of the model config its runs
    build from :data:`~intent_decision.methods.REGISTRY`: constant-velocity futures, the
    scenario's decision period), so both learners read the same numbers. Call
    :meth:`reset` at every episode start, :meth:`__call__` on each table before acting
    and :meth:`applied` with the maneuver sent.

    :param scenario: the scenario (its road and target speeds).
    :param ego_only: return the ego's row alone (observation ``ego_check``).
    :param source: the joint method whose check it is.
    """

    def __init__(
        self, scenario: str, ego_only: bool = False, source: str = "ppo_ablation_plan"
    ) -> None:
        from intent_decision.learning.config import load_config
        from intent_decision.learning.joint_ppo import _scenario_info
        from intent_decision.methods import get_method
        from intent_decision.planning.shield import plan_checker

        method = get_method(source)
        config = load_config(
            None, {**method.config, "scenario": scenario, "method": method.learner}
        )
        n_svs, dt, _ = _scenario_info(scenario)
        self.check = plan_checker(scenario, config.model_config(n_svs, dt))
        self.check.reset()
        self.ego_only = bool(ego_only)

    def reset(self) -> None:
        self.check.reset()

    def __call__(self, table: np.ndarray, state: np.ndarray) -> np.ndarray:
        """State matrix ``state`` ``(1 + N, 7)`` with the check of ``table`` (its vehicle
        table) in five more columns of the ego's row: ``(1 + N, 7 + 5)`` (``(1, 7 + 5)``,
        the ego's row alone, with ``ego_only``), the check's values in ``[0, 1]`` (the time
        to each maneuver's first predicted collision as a fraction of the check's horizon;
        1: none)."""
        plan = self.check.clearances(table, None)
        rows = 1 if self.ego_only else state.shape[0]
        out = np.zeros((rows, state.shape[1] + plan.shape[0]), dtype=np.float32)
        out[:, : state.shape[1]] = state[:rows]
        out[0, state.shape[1] :] = plan
        return out

    def applied(self, action: int) -> None:
        """The maneuver sent after the last :meth:`__call__`."""
        self.check.follow(int(action))


class PlanObservation(gym.Wrapper):
    """Vehicle table ``(1 + N, 8)`` -> state matrix with the candidates' check,
    ``(1 + N, 7 + 5)``, or the ego's row with it, ``(1, 7 + 5)`` (``ego_only``;
    :class:`PlanInput`), the check tracking the maneuvers stepped."""

    def __init__(
        self, env: gym.Env, scenario: str, config: StateMatrixConfig, ego_only: bool = False
    ) -> None:
        super().__init__(env)
        self.config = config
        self.plan = PlanInput(scenario, ego_only=ego_only)
        rows = 1 if ego_only else env.observation_space.shape[0]
        self.observation_space = gym.spaces.Box(
            -1.0, 1.0, shape=(rows, N_STATE_COLUMNS + N_PLAN_COLUMNS), dtype=np.float32
        )

    def _observation(self, table: np.ndarray) -> np.ndarray:
        return self.plan(table, state_matrix(table, self.config))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        table, info = self.env.reset(seed=seed, options=options)
        self.plan.reset()
        return self._observation(table), info

    def step(self, action):
        self.plan.applied(int(np.asarray(action).reshape(-1)[0]))
        table, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(table), reward, terminated, truncated, info


def check_observation(method: str, observation: str) -> str:
    """``observation`` if it is one ``method``'s model can take (:data:`OBSERVATIONS`).

    :raises ValueError: an unknown observation, one with the check for a method without
        it, or one without the check for :data:`PLAN_METHODS`.
    """
    if observation not in OBSERVATIONS:
        raise ValueError(
            f"{method}: observation must be one of {', '.join(OBSERVATIONS)}, got {observation!r}"
        )
    allowed = OBSERVATIONS[1:] if method in PLAN_METHODS else OBSERVATIONS[:1]
    if observation not in allowed:
        raise ValueError(
            f"{method}: observation must be {' or '.join(allowed)}, got {observation!r}"
        )
    return observation


def observation_wrapper(observation: str, scenario: str) -> Callable[[gym.Env], gym.Env]:
    """The wrapper between a scenario env and a model taking ``observation``
    (:data:`OBSERVATIONS`): the state matrix, with the candidates' check for
    ``state_check`` and ``ego_check``."""
    config = _state_matrix_config(scenario)
    if observation == "state":
        return lambda env: StateMatrixObservation(env, config)
    ego_only = observation == "ego_check"
    return lambda env: PlanObservation(env, scenario, config, ego_only=ego_only)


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


def _make_callback(
    run_dir: Path, total_timesteps: int, log_every: int, progress: bool, tensorboard: bool
):
    """SB3 callback writing our learner's ``metrics.csv``/TensorBoard rows + a tqdm bar.

    One row per rollout for A2C/PPO (as our learner) and one per ``log_every`` env steps
    for DQN; episode metrics are means over the episodes ended since the previous row.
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
            elapsed = max(time.perf_counter() - self.t0, 1e-9)
            metrics: dict[str, float | None] = {
                "time": elapsed,
                "charts/episodes": self.episodes,
                "charts/sps": step / elapsed,
            }
            if self.returns:
                metrics["charts/episodic_return"] = float(np.mean(self.returns))
                metrics["charts/episodic_length"] = float(np.mean(self.lengths))
                metrics["charts/success_rate"] = float(np.mean(self.succ))
            for key, name in SB3_LOSS_KEYS.items():
                if key in self.model.logger.name_to_value:
                    metrics[name] = float(self.model.logger.name_to_value[key])
            if "train/entropy_loss" in self.model.logger.name_to_value:
                metrics["losses/entropy"] = -float(
                    self.model.logger.name_to_value["train/entropy_loss"]
                )
            if "rollout/exploration_rate" in self.model.logger.name_to_value:
                metrics["charts/epsilon"] = float(
                    self.model.logger.name_to_value["rollout/exploration_rate"]
                )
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


def _algorithm(method: str):
    import stable_baselines3

    return getattr(stable_baselines3, ALGORITHMS[method])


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
    return _algorithm(method)(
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

    params = load_config(method, config_path)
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


# --------------------------------------------------------------------------- policy


class BaselineCheckpointMismatchError(_MismatchBase):
    """An SB3 checkpoint used on a scenario or observation shape it was not trained for."""


def expected_obs_shape(scenario: str, observation: str = "state") -> tuple[int, int]:
    """Shape of the ``observation`` (:data:`OBSERVATIONS`) on ``scenario``: the state
    matrix ``(1 + n_svs, 7)``, with the check's five columns for ``state_check``, the
    ego's row with them ``(1, 12)`` for ``ego_check``."""
    from intent_decision.scenarios import get_scenario

    if observation == "ego_check":
        return 1, N_STATE_COLUMNS + N_PLAN_COLUMNS
    extra = N_PLAN_COLUMNS if observation == "state_check" else 0
    return 1 + int(get_scenario(scenario).n_svs), N_STATE_COLUMNS + extra


def sidecar_observation(meta: dict[str, Any]) -> str:
    """The observation a checkpoint's sidecar records (``config.observation``; ``state``
    where it records none)."""
    return str((meta.get("config") or {}).get("observation", "state"))


class SB3Policy:
    """A trained SB3 model as a :class:`intent_decision.policies.Policy`.

    ``act`` turns the vehicle table into the model's ``observation``
    (:data:`OBSERVATIONS`: the scenario's state matrix, with the candidates' check for
    ``sb3_ppo_plan``, tracked over the episode: :meth:`reset` starts one) and returns the
    model's deterministic action.
    """

    def __init__(
        self,
        model,
        scenario: str,
        name: str,
        meta: dict[str, Any] | None = None,
        observation: str = "state",
    ):
        self.model = model
        self.scenario = scenario
        self.name = name
        self.meta = dict(meta or {})
        self.observation = check_observation(name, observation)
        self._sm_config = _state_matrix_config(scenario)
        self._plan = (
            None
            if observation == "state"
            else PlanInput(scenario, ego_only=observation == "ego_check")
        )

    @classmethod
    def from_checkpoint(cls, path: str | Path, scenario: str) -> SB3Policy:
        """Load ``model.zip`` (with its ``model.json`` sidecar) for ``scenario``.

        :raises BaselineCheckpointMismatchError: if the sidecar's scenario or observation
            shape differ from ``scenario``'s.
        :raises FileNotFoundError: if the sidecar is missing.
        """
        path = Path(path)
        sidecar = path.with_suffix(".json")
        if not sidecar.is_file():
            raise FileNotFoundError(f"{path}: missing sidecar {sidecar.name}")
        meta = json.loads(sidecar.read_text())
        if meta.get("scenario") != scenario:
            raise BaselineCheckpointMismatchError(
                f"{path} was trained on scenario {meta.get('scenario')!r}, not {scenario!r}"
            )
        method = meta.get("method")
        if method not in METHODS:
            raise BaselineCheckpointMismatchError(f"{path}: unknown method {method!r}")
        observation = sidecar_observation(meta)
        try:
            check_observation(method, observation)
        except ValueError as err:
            raise BaselineCheckpointMismatchError(f"{path}: {err}") from None
        expected = list(expected_obs_shape(scenario, observation))
        if list(meta.get("obs_shape", [])) != expected:
            raise BaselineCheckpointMismatchError(
                f"{path} expects observations of shape {meta.get('obs_shape')}, "
                f"{method} ({observation}) on scenario {scenario!r} gives {expected}"
            )
        model = _algorithm(method).load(path, device="cpu")
        if list(model.observation_space.shape) != expected:
            raise BaselineCheckpointMismatchError(
                f"{path}: model observation shape {list(model.observation_space.shape)} "
                f"!= {expected}"
            )
        return cls(model, scenario, name=method, meta=meta, observation=observation)

    def reset(self, seed: int | None = None) -> None:
        """A new episode: the check forgets what it tracked (the MLP itself is stateless)."""
        if self._plan is not None:
            self._plan.reset()

    def act(self, table: np.ndarray) -> int:
        action = self.propose(table)
        self.applied(action)
        return action

    def propose(self, table: np.ndarray) -> int:
        """The model's maneuver for ``table``; call :meth:`applied` with the one sent
        (:meth:`act` does both; a safety layer between them may send another)."""
        obs = state_matrix(table, self._sm_config)
        if self._plan is not None:
            obs = self._plan(table, obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return int(np.asarray(action).reshape(-1)[0])

    def applied(self, action: int) -> None:
        """The maneuver sent after the last :meth:`propose` (the check tracks it)."""
        if self._plan is not None:
            self._plan.applied(action)


# --------------------------------------------------------------------------- loader


class LoadedBaseline(NamedTuple):
    """What :func:`load_baseline` returns; unpack it as ``model, wrap_env``.

    * ``model``: the SB3 model (``DQN``, ``A2C`` or ``PPO``), on the CPU;
    * ``wrap_env(env=None)``: ``env`` (default: ``gymnasium.make`` of the checkpoint's
      scenario id) wrapped in :class:`StateMatrixObservation` (:class:`PlanObservation`
      for ``sb3_ppo_plan``), so its observations are the ``(1 + N, 7)`` state matrices
      the model takes (``sb3_ppo_plan``: the ego's row with the check, ``(1, 12)``, or
      the state matrix with it, ``(1 + N, 12)``: the sidecar's ``observation``).
    """

    model: Any
    wrap_env: Callable[..., gym.Env]


def load_baseline(path: str | Path, scenario: str | None = None) -> LoadedBaseline:
    """Load an SB3 baseline checkpoint (``.zip`` + ``.json`` sidecar) ready to act.

    The baselines see the scenario's state matrix ``(1 + N, 7)``, the scenarios give the
    vehicle table ``(1 + N, 8)``; ``wrap_env`` puts the same transform
    (:class:`StateMatrixObservation`, the scenario's config) between them::

        model, wrap_env = load_baseline("checkpoints/straight_road/sb3_ppo_seed1.zip")
        env = wrap_env(gymnasium.make("intent_decision/straight_road-v0"))
        action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)

    :param path: the ``.zip``; a relative path that does not exist is looked up among the
        shipped files (source tree, then ``share/intent_decision``), so
        ``checkpoints/<scenario>/sb3_*.zip`` works from any directory once installed.
    :param scenario: the scenario to act on (default: the sidecar's); refused when the
        checkpoint was trained on another one.
    :raises FileNotFoundError: no such checkpoint, or no sidecar.
    :raises BaselineCheckpointMismatchError: other scenario or observation shape; also
        raised by ``wrap_env`` for an env whose observation is not the scenario's table.
    """
    path = Path(path)
    if not path.is_file() and not path.is_absolute():
        from intent_decision.resources import package_file

        path = package_file(path)
    if not path.is_file():
        raise FileNotFoundError(f"no SB3 checkpoint {path}")
    if scenario is None:
        sidecar = path.with_suffix(".json")
        if not sidecar.is_file():
            raise FileNotFoundError(f"{path}: missing sidecar {sidecar.name}")
        scenario = json.loads(sidecar.read_text()).get("scenario")
        if not isinstance(scenario, str):
            raise BaselineCheckpointMismatchError(f"{sidecar}: no scenario recorded")
    policy = SB3Policy.from_checkpoint(path, scenario)
    rows = expected_obs_shape(scenario)[0]
    wrapper = observation_wrapper(policy.observation, scenario)

    def wrap_env(env: gym.Env | None = None) -> gym.Env:
        """``env`` (default: a new ``intent_decision/<scenario>-v0``) -> state matrices."""
        if env is None:
            from intent_decision.scenarios import gym_id

            env = gym.make(gym_id(scenario))
        shape = tuple(env.observation_space.shape or ())
        if shape != (rows, N_TABLE_COLUMNS):
            raise BaselineCheckpointMismatchError(
                f"{path} acts on the {scenario} vehicle table {(rows, N_TABLE_COLUMNS)}, "
                f"the env observes {shape}"
            )
        return wrapper(env)

    return LoadedBaseline(policy.model, wrap_env)
