"""The Stable-Baselines3 baselines of Table II (their methods and algorithms) and what
their models observe.

Each baseline acts on the scenario's vehicle table ``(1 + N, 8)`` turned into the paper's
state matrix ``S_t`` by :class:`StateMatrixObservation` (shape ``(1 + N, 7)``, here
``(9, 7)``, kept 2-D; SB3's ``MlpPolicy`` flattens it with its ``FlattenExtractor``, so
the MLP sees the 63 numbers).

``sb3_ppo_plan`` (beyond the paper) is SB3 PPO given what ``ppo_ablation_plan``'s policy
reads besides the state matrix: the candidates' check
(:meth:`~intent_decision.planning.shield.PredictionShield.clearances` on the SVs'
constant-velocity futures, tracked over the episode with the maneuvers applied), appended
to the ego's row of ``S_t`` as five more columns (:class:`PlanInput`). The harness key
``observation`` (:data:`OBSERVATIONS`) says what the model sees: ``ego_check``, the
default of ``sb3_ppo_plan``, is the ego's row with the check, ``(1, 7 + 5)``; ``state_check``
the whole state matrix with the check on the ego's row and zeros on the SV rows,
``(1 + N, 7 + 5)``; ``state`` (the other baselines) the state matrix alone.

Used by the training (:mod:`~intent_decision.learning.baselines`) and by the trained
model's policy (:mod:`~intent_decision.learning.sb3_policy`) alike, so both see the same
numbers.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from intent_decision.features.state_matrix import (
    N_STATE_COLUMNS,
    StateMatrixConfig,
    state_matrix,
)
from intent_decision.methods import REGISTRY, SB3

#: Methods implemented here (the ``sb3`` family of :data:`~intent_decision.methods.REGISTRY`).
METHODS: tuple[str, ...] = SB3
#: The SB3 algorithm of each method.
ALGORITHMS: dict[str, str] = {name: REGISTRY[name].algorithm for name in SB3}
#: Methods whose model also reads the candidates' check (:class:`PlanInput`).
PLAN_METHODS: tuple[str, ...] = tuple(name for name in SB3 if REGISTRY[name].plan_check)
#: What a baseline's model observes (harness key ``observation``): the state matrix
#: ``(1 + N, 7)``; the state matrix with the check on the ego's row ``(1 + N, 7 + 5)``; the
#: ego's row with the check ``(1, 7 + 5)``. The last two are for :data:`PLAN_METHODS` only.
OBSERVATIONS: tuple[str, ...] = ("state", "state_check", "ego_check")
#: Columns the check adds to the state matrix (one per maneuver).
N_PLAN_COLUMNS = 5


def algorithm_class(method: str):
    """The Stable-Baselines3 class of ``method`` (``DQN``, ``A2C``, ``PPO``)."""
    import stable_baselines3

    return getattr(stable_baselines3, ALGORITHMS[method])


def scenario_state_matrix(scenario: str) -> StateMatrixConfig:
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
    config = scenario_state_matrix(scenario)
    if observation == "state":
        return lambda env: StateMatrixObservation(env, config)
    ego_only = observation == "ego_check"
    return lambda env: PlanObservation(env, scenario, config, ego_only=ego_only)


def expected_obs_shape(scenario: str, observation: str = "state") -> tuple[int, int]:
    """Shape of the ``observation`` (:data:`OBSERVATIONS`) on ``scenario``: the state
    matrix ``(1 + n_svs, 7)``, with the check's five columns for ``state_check``, the
    ego's row with them ``(1, 12)`` for ``ego_check``."""
    from intent_decision.scenarios import get_scenario

    if observation == "ego_check":
        return 1, N_STATE_COLUMNS + N_PLAN_COLUMNS
    extra = N_PLAN_COLUMNS if observation == "state_check" else 0
    return 1 + int(get_scenario(scenario).n_svs), N_STATE_COLUMNS + extra
