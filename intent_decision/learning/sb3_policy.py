"""A trained Stable-Baselines3 baseline as a policy: :class:`SB3Policy` wraps a saved model
in the :class:`intent_decision.policies.Policy` protocol; :meth:`SB3Policy.from_checkpoint`
refuses a model trained on another scenario or observation shape. :func:`load_baseline`
is the user-facing loader: the model plus the wrapper that turns a scenario env's
observations into its state matrices.

A checkpoint is ``final.zip`` (the SB3 model) with its sidecar ``final.json`` (method,
scenario, n_svs, obs shape, config, ...), as
:func:`~intent_decision.learning.baselines.train_baseline` writes them.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from intent_decision.features.state_matrix import state_matrix
from intent_decision.features.vehicle_table import N_COLUMNS as N_TABLE_COLUMNS
from intent_decision.learning.sb3_observations import (
    METHODS,
    PlanInput,
    algorithm_class,
    check_observation,
    expected_obs_shape,
    observation_wrapper,
    scenario_state_matrix,
)

# our checkpoints' mismatch error, so callers catch one exception for both kinds
from intent_decision.models.checkpoint import CheckpointMismatchError as _MismatchBase


class BaselineCheckpointMismatchError(_MismatchBase):
    """An SB3 checkpoint used on a scenario or observation shape it was not trained for."""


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
        self._sm_config = scenario_state_matrix(scenario)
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
        model = algorithm_class(method).load(path, device="cpu")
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
