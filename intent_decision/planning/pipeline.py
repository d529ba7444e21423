"""The decision pipeline: one ROS-free, episode-aware path from vehicle tables to maneuvers.

Every host decides through :class:`DecisionPipeline`: ``intent-decision evaluate`` and
``render`` (through :class:`IntentAgentPolicy`), predictor_node, planner_node and
decision_node. It owns, per episode, everything between a vehicle table and the maneuver
applied:

1. the SVs' histories (one :class:`~intent_decision.features.trajectory_buffer.TrajectoryBuffer`
   keyed by vehicle id);
2. the prediction (intentions, and the decoded futures where a check needs them);
3. the plan check of a ``plan_features`` checkpoint (``ours_plan``): the candidates'
   clearances the policy reads, tracking the maneuvers applied;
4. the policy's proposal, held for the checkpoint's ``decision_period``;
5. the safety layer (the prediction shield, ``ours_shield``) between the proposal and the
   maneuver;
6. what was applied, which the next plan check follows.

A host calls :meth:`DecisionPipeline.observe` when a state arrives and
:meth:`DecisionPipeline.decide` when it can answer it (planner_node: once the state's
intentions came, or without them after its time-out), or :meth:`DecisionPipeline.step`
for both at once (evaluate, decision_node: predictor and policy in one pass of the model).

**Episodes.** A state starts a new episode when its ``episode`` differs from the last
observed one or its ``step`` does not increase (a restarted simulator): histories, the
plan check's tracking, the safety layer and the held maneuver start afresh. An answer to a
state of an episode left behind (planner_node may answer an episode's last state after the
next episode's first state arrived) is decided on a fresh safety layer and is not followed
by the plan check of the new episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.methods import policy_name
from intent_decision.models.agent import IntentAgent, ManeuverHold, fit_rows
from intent_decision.planning.shield import PredictionShield, ShieldConfig, plan_checker

if TYPE_CHECKING:
    from intent_decision.planning.interactive import InteractiveConfig


class SafetyLayer(Protocol):
    """What sits between the policy's proposal and the maneuver sent (the prediction
    shield; a planner that may replace the proposal)."""

    def reset(self) -> None:
        """Forget the episode's tracking (called at every episode start)."""

    def choose(self, table: np.ndarray, futures: np.ndarray | None, proposal: int) -> int:
        """The maneuver to send for the padded table ``(1+N, 8)``, the SVs' decoded
        futures ``(N, H, 2)`` (or None) and the policy's ``proposal``."""


@dataclass
class _Vetoes:
    vetoes: int = 0


class PlannerLayer:
    """The interactive planner (:class:`~.interactive.InteractivePlanner`: ego maneuver
    sequences against SVs that react, each on its most likely route) as the pipeline's
    safety layer: it reads the table (and the map), not the decoded futures; the policy's
    proposal breaks its ties. :attr:`stats` counts its overrides as ``vetoes``."""

    def __init__(self, scenario: str, config: InteractiveConfig, dt: float) -> None:
        """:raises ValueError: highway-env (its road model's lanes) is not installed."""
        try:
            from intent_decision.planning.interactive import InteractivePlanner

            self.planner = InteractivePlanner(scenario, config, dt=dt)
        except ImportError as exc:
            raise ValueError(
                f"the interactive planner needs highway-env ({exc}); install the full kit: "
                "pip install 'intent_decision[train]'"
            ) from None

    @property
    def stats(self) -> _Vetoes:
        return _Vetoes(int(self.planner.stats.overrides))

    def reset(self) -> None:
        self.planner.reset()

    def choose(self, table: np.ndarray, futures: np.ndarray | None, proposal: int) -> int:
        return int(self.planner.choose(table, int(proposal)))


@dataclass
class Observation:
    """One state as the pipeline prepared it (:meth:`DecisionPipeline.observe`)."""

    episode: int
    """Pipeline episode (a counter: increases at every new episode the pipeline sees)."""
    step: int
    """The state's step index in its episode (what the held maneuver is keyed by)."""
    table: np.ndarray
    """The padded float32 vehicle table ``(1+N, 8)`` the model sees."""
    hist: np.ndarray | None = None
    """SV histories ``(N, H, 6)`` (None where nothing needs them)."""
    mask: np.ndarray | None = None
    """Their masks ``(N, H)``."""
    futures: np.ndarray | None = None
    """The SVs' decoded futures ``(N, H, 2)`` [m], world frame, where a check needs them."""
    plan: np.ndarray | None = None
    """The candidates' clearances ``(5,)`` of a ``plan_features`` checkpoint."""
    intentions: np.ndarray | None = None
    """The SVs' intentions ``(N, D)`` where they were predicted with the futures."""


@dataclass
class Decision:
    """What :meth:`DecisionPipeline.step` decided for one state."""

    action: int
    """The maneuver applied (0..4)."""
    intentions: np.ndarray | None
    """The SVs' intentions ``(N, D)`` (None for a checkpoint without the predictor)."""
    observation: Observation
    """The state as prepared (table, histories, futures, plan)."""


class DecisionPipeline:
    """See the module docstring.

    :param agent: the loaded checkpoint (:class:`~intent_decision.models.agent.IntentAgent`).
    :param shield: the prediction shield's config (None: no safety layer).
    :param decode: also decode the SVs' futures when nothing else needs them (display,
        the prediction error of ``evaluate``).
    :param decides: False for a host that only predicts (predictor_node): histories and
        intentions, no plan check, no safety layer.
    :param planner: the interactive planner's config, the safety layer instead of a shield
        (:class:`PlannerLayer`).
    :raises ValueError: a shield that does not fit the checkpoint (decoded futures without
        a predictor, a horizon beyond the predictor's), a safety layer where nothing
        decides, or both a shield and a planner.
    """

    def __init__(
        self,
        agent: IntentAgent,
        shield: ShieldConfig | None = None,
        decode: bool = False,
        decides: bool = True,
        planner: InteractiveConfig | None = None,
    ) -> None:
        if (shield is not None or planner is not None) and not decides:
            raise ValueError("a pipeline that only predicts has no safety layer")
        if shield is not None and planner is not None:
            raise ValueError("one safety layer: the shield or the interactive planner")
        self.agent = agent
        self.decode = bool(decode)
        self.decides = bool(decides)
        self.check: PredictionShield | None = None
        if agent.plan_features and decides:
            self.check = plan_checker(agent.scenario, agent.config)
        self.safety: SafetyLayer | None = None
        self.shield_config = shield
        if shield is not None:
            self.safety = self._shield(shield)
        if planner is not None:
            self.safety = PlannerLayer(agent.scenario, planner, float(agent.config.spectral.dt))
        self.buffer = TrajectoryBuffer(agent.horizon)
        self.hold = ManeuverHold(agent.decision_period)
        self._episode = -1  # pipeline episode of the last observed state
        self._source: tuple[int, int] | None = None  # (episode, step) of that state
        self._applied: int | None = None  # the maneuver applied, not followed yet
        self._safety_episode: int | None = None  # the episode the safety layer tracks

    def _shield(self, config: ShieldConfig) -> PredictionShield:
        agent = self.agent
        if config.predictions != "cv" and not agent.use_intentions:
            raise ValueError(
                "this checkpoint has no predictor (PPO ablation): use the shield's predictions cv"
            )
        dt = float(agent.config.spectral.dt)
        shield = PredictionShield(agent.scenario, config, dt=dt)
        if shield.steps > agent.horizon:
            raise ValueError(
                f"shield horizon {config.horizon_s} s exceeds the predictor's "
                f"({agent.horizon} steps of {dt} s)"
            )
        return shield

    # ------------------------------------------------------------------ what it needs
    @property
    def shield(self) -> PredictionShield | None:
        """The prediction shield when it is the safety layer (else None)."""
        return self.safety if isinstance(self.safety, PredictionShield) else None

    @property
    def vetoes(self) -> int:
        """Proposals the safety layer replaced so far (0 without one)."""
        stats = getattr(self.safety, "stats", None)
        return int(stats.vetoes) if stats is not None else 0

    def _check_decodes(self) -> bool:
        """The plan check reads decoded futures (else constant velocity alone)."""
        cfg = self.agent.config
        return self.check is not None and self.agent.use_intentions and cfg.plan_predictions != "cv"

    def _shield_decodes(self) -> bool:
        return self.shield_config is not None and self.shield_config.predictions != "cv"

    def needs_futures(self) -> bool:
        """Whether a decision reads the SVs' decoded futures (the plan check, the shield,
        or ``decode``)."""
        use = self.agent.use_intentions
        return self._check_decodes() or (use and (self._shield_decodes() or self.decode))

    # ------------------------------------------------------------------ episodes
    def reset(self) -> None:
        """Forget everything: the next state starts a new episode."""
        self._source = None

    def _start_episode(self) -> None:
        self._episode += 1
        self.buffer.reset()
        self.hold.reset()
        self._applied = None
        if self.check is not None:
            self.check.reset()

    # ------------------------------------------------------------------ the calls
    def observe(
        self,
        table: np.ndarray,
        episode: int = 0,
        step: int = 0,
        futures: bool = True,
        predict: bool = False,
    ) -> Observation:
        """Prepare state ``(episode, step)`` with vehicle table ``table`` ``(1+K, 8)``:
        its padded table, the SVs' histories (pushed), the decoded futures a check needs
        (``futures=False``: those of the shield and display left to the caller, which
        decodes them in its own pass), with ``predict`` the intentions decoded in the
        same pass, and the plan check (after following the maneuver applied to the
        previous state)."""
        if self._source is None or episode != self._source[0] or step <= self._source[1]:
            self._start_episode()
        self._source = (int(episode), int(step))
        agent = self.agent
        tab = fit_rows(table, agent.n_svs)
        obs = Observation(self._episode, int(step), tab)
        if agent.use_intentions or self.needs_futures() or not self.decides:
            self.buffer.push(tab)
            obs.hist, obs.mask = agent.sv_histories(self.buffer, tab)
        if self.needs_futures() and (futures or self._check_decodes()):
            if predict:
                obs.intentions, obs.futures = agent.predict_and_decode(obs.hist, obs.mask)
            else:
                obs.futures = agent.decode_trajectories(obs.hist, obs.mask)
        if self.check is not None:
            if self._applied is not None:  # consumed: a state never answered follows nothing
                self.check.follow(self._applied)
                self._applied = None
            obs.plan = self.check.clearances(tab, obs.futures if self._check_decodes() else None)
        return obs

    def intentions(self, obs: Observation) -> np.ndarray:
        """The SVs' intentions ``(N, D)`` of an observed state (the predictor)."""
        return self.agent.predict_intentions(obs.hist, obs.mask)

    def decide(self, obs: Observation, intentions: np.ndarray | None = None) -> int:
        """The maneuver applied for an observed state: the policy's proposal on
        ``intentions`` ``(K, D)`` (rows follow the table's SV rows; None: from the
        states alone), held for the decision period, through the safety layer."""
        proposal = self.agent.act(obs.table, intentions, deterministic=True, plan=obs.plan)
        return self.apply(obs, proposal)

    def apply(self, obs: Observation, proposal: int) -> int:
        """The maneuver applied for ``obs`` when the policy proposes ``proposal``: held
        (``decision_period``), through the safety layer; what the plan check follows."""
        action = self.hold.hold(obs.episode, obs.step, proposal)
        if self.safety is not None:
            if obs.episode != self._safety_episode:  # an episode of its own: fresh tracking
                self._safety_episode = obs.episode
                self.safety.reset()
            futures = obs.futures if self._shield_decodes() else None
            action = int(self.safety.choose(obs.table, futures, action))
        self.applied(action, obs.episode)
        return action

    def applied(self, action: int, episode: int | None = None) -> None:
        """Tell the pipeline that ``action`` was applied to the last state of ``episode``
        (default: the current one), so the next plan check follows it; an answer of an
        episode left behind is ignored."""
        if episode is None or episode == self._episode:
            self._applied = int(action)

    def step(self, table: np.ndarray, episode: int = 0, step: int = 0) -> Decision:
        """:meth:`observe` and :meth:`decide` with the pipeline's own predictor, in one pass
        of the model where the checkpoint allows (the same numbers as the two calls)."""
        agent = self.agent
        fused = self.check is None and agent.use_intentions
        obs = self.observe(table, episode, step, futures=not fused, predict=True)
        if not agent.use_intentions:  # no predictor: the policy on the states alone
            return Decision(self.decide(obs, None), None, obs)
        if fused:  # predictor, actor (and decoder) in one graph
            decode = self.needs_futures()
            p, proposal, *xy = agent.decide(obs.table, obs.hist, obs.mask, decode=decode)
            obs.futures = xy[0] if xy else None
            return Decision(self.apply(obs, proposal), p, obs)
        p = obs.intentions if obs.intentions is not None else self.intentions(obs)
        return Decision(self.decide(obs, p), p, obs)


class IntentAgentPolicy:
    """The evaluation :class:`~intent_decision.policies.Policy` of a checkpoint (our method,
    its ablations, ``shield`` on top): :class:`DecisionPipeline` driven by ``act``.

    The decoded futures of rows 1..N of the last table (``decode_at_inference``, a check
    or the shield) are in :attr:`last_trajectories` (``(N, H, 2)``, world frame), the
    intentions in :attr:`last_intentions`.
    """

    def __init__(
        self,
        agent: IntentAgent,
        decode_at_inference: bool | None = None,
        shield: ShieldConfig | None = None,
        planner: InteractiveConfig | None = None,
    ) -> None:
        self.agent = agent
        decode = agent.decode_at_inference if decode_at_inference is None else decode_at_inference
        self.pipeline = DecisionPipeline(agent, shield, decode=bool(decode), planner=planner)
        layer = "shield" if shield is not None else "interactive" if planner is not None else ""
        self.name = policy_name(agent.use_intentions, agent.plan_features, layer)
        self.last_intentions: np.ndarray | None = None
        self.last_trajectories: np.ndarray | None = None
        self._steps = 0  # tables seen since reset

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        scenario: str | None,
        backend: str | None = None,
        shield: ShieldConfig | None = None,
        planner: InteractiveConfig | None = None,
    ) -> IntentAgentPolicy:
        return cls(IntentAgent.load(path, scenario, backend), shield=shield, planner=planner)

    @property
    def decode_at_inference(self) -> bool:
        """Decode the SVs' futures at every decision (display, prediction error)."""
        return self.pipeline.decode

    @decode_at_inference.setter
    def decode_at_inference(self, value: bool) -> None:
        self.pipeline.decode = bool(value)

    @property
    def check(self) -> PredictionShield | None:
        """The plan check of a ``plan_features`` checkpoint."""
        return self.pipeline.check

    @property
    def shield(self) -> PredictionShield | None:
        """The prediction shield (with ``shield``)."""
        return self.pipeline.shield

    def reset(self, seed: int | None = None) -> None:
        self.pipeline.reset()
        self.last_intentions = self.last_trajectories = None
        self._steps = 0

    def applied(self, action: int) -> None:
        """Tell the policy that ``action`` was applied instead of what :meth:`act`
        returned (a safety layer outside the pipeline; the plan check follows it)."""
        self.pipeline.applied(action)

    def act(self, table: np.ndarray) -> int:
        decision = self.pipeline.step(np.asarray(table, dtype=np.float32), 0, self._steps)
        self._steps += 1
        self.last_intentions = decision.intentions
        self.last_trajectories = decision.observation.futures
        return decision.action
