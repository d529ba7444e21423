"""Rollout collection for joint PPO: one process's training envs stepped with the current
model (:class:`RolloutCollector`) into a rollout's storage (:class:`RolloutBuffer`), and
each env's state between rollouts for the checkpoints (:class:`EnvState`).

Envs and autoreset. A :class:`RolloutCollector` steps its envs
(:class:`~intent_decision.learning.workers.EnvWorkers`, in its own process; each process
of a :class:`~intent_decision.learning.collectors.ParallelCollector` or
:class:`~intent_decision.learning.ray_collectors.RayCollector` runs one
:class:`RolloutCollector` over its slice of the envs) each on its own, with
no autoreset of any kind: when an env ends (terminated or truncated) its ``step``
returns the *final* observation and the collector resets just that env with the next
seed of its :class:`~intent_decision.seeding.TrainingSeeds` stream. So every episode
starts from a training seed (>= 1_000_000), no transition ever spans an episode
boundary, and no step is wasted on Gymnasium 1.x's default NEXT_STEP autoreset (where
the step after a done returns the reset obs with reward 0 and ignores the action).
Truncation (timeout) bootstraps with ``V(final obs)`` (the final obs is pushed into the
env's trajectory buffer to get its intentions first); termination (success, collision,
off-road) does not. :meth:`RolloutCollector.collect` says how the steps and the
inference interleave.

Held maneuvers and plan features. With a ``decision_period`` > 1 the policy decides at
an episode's first step and every ``decision_period`` steps after it; the steps between
repeat its maneuver and are stored with ``decision`` False (no transition of the
policy's). A ``plan_features`` model's policy also reads each env's check of the
candidate maneuvers (:func:`~intent_decision.planning.shield.plan_checker`) against the
decoded futures, tracked over the episode, in front of the intentions.

Storage (``T = n_steps`` per env, ``E = n_envs``, ``N`` SV rows, ``H`` horizon, ``D``
intention width), all numpy, see :class:`RolloutBuffer`; :meth:`RolloutBuffer.finalize`
adds what the update trains on (:mod:`~intent_decision.learning.targets`: GAE advantages
and returns, the prediction targets).

Checkpoints (``--resume``). Between two rollouts each env is fully described by an
:class:`EnvState` (:meth:`RolloutCollector.env_states`): a deep copy of the env itself
(mid-episode: the simulator, its vehicles, its ``np_random``), its seed stream, the
episode's bookkeeping, its trajectory buffer, held maneuver and plan check. A collector
given them back (:meth:`RolloutCollector.load_env_states`) continues every env exactly
where it was, whichever process and slice it now runs in.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.features.vehicle_table import ID, PRESENCE
from intent_decision.learning.targets import compute_gae, prediction_targets
from intent_decision.learning.workers import EnvFactory, EnvWorkers
from intent_decision.models.networks import IntentModel, with_plan
from intent_decision.models.traced import TracedGraphs, latest_sample, sample_maneuver
from intent_decision.planning.shield import PredictionShield, plan_checker
from intent_decision.seeding import TrainingSeeds


def scenario_env_factory(scenario: str, **overrides: Any) -> EnvFactory:
    """A picklable factory for :func:`intent_decision.scenarios.make_env`."""
    import functools

    from intent_decision.scenarios import make_env

    return functools.partial(make_env, scenario, None, **overrides)


@dataclass
class RolloutBuffer:
    """One rollout, arrays shaped ``(T, E, ...)``."""

    tables: np.ndarray  # (T, E, 1+N, 8) observed vehicle table at t
    next_tables: np.ndarray  # (T, E, 1+N, 8) table returned by step t (final obs at an end)
    states: np.ndarray  # (T, E, 1+N, 7) state matrix S_t
    hist: np.ndarray  # (T, E, N, H, 6) SV histories (world frame) at t
    hist_mask: np.ndarray  # (T, E, N, H) bool
    intentions: np.ndarray  # (T, E, N, D) P_t used by the policy (detached; plan_features:
    # (T, E, 1+N, D), the ego's row with the plan features in front)
    ids: np.ndarray  # (T, E, N) int64 SV ids (rows 1..N)
    sv_present: np.ndarray  # (T, E, N) bool
    actions: np.ndarray  # (T, E) int64
    logprobs: np.ndarray  # (T, E) float32
    values: np.ndarray  # (T, E) float32
    rewards: np.ndarray  # (T, E) float32
    terminated: np.ndarray  # (T, E) bool
    truncated: np.ndarray  # (T, E) bool
    final_values: np.ndarray  # (T, E) V(final obs) where truncated, else 0
    decision: np.ndarray | None = None  # (T, E) bool: the policy decided at t (else held)
    last_values: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))  # (E,)
    advantages: np.ndarray | None = None
    returns: np.ndarray | None = None
    future: np.ndarray | None = None  # (T, E, N, H, 6) prediction targets
    future_mask: np.ndarray | None = None  # (T, E, N, H)

    @property
    def n_steps(self) -> int:
        return self.actions.shape[0]

    @property
    def n_envs(self) -> int:
        return self.actions.shape[1]

    @classmethod
    def allocate(
        cls, T: int, E: int, n_svs: int, horizon: int, dim: int, plan: bool = False
    ) -> RolloutBuffer:
        """Zeroed storage; with ``plan`` the intentions get the ego's row in front
        (``(T, E, 1+N, D)``, :func:`~intent_decision.models.networks.with_plan`)."""
        f32 = np.float32
        return cls(
            tables=np.zeros((T, E, 1 + n_svs, 8), f32),
            next_tables=np.zeros((T, E, 1 + n_svs, 8), f32),
            states=np.zeros((T, E, 1 + n_svs, 7), f32),
            hist=np.zeros((T, E, n_svs, horizon, 6), f32),
            hist_mask=np.zeros((T, E, n_svs, horizon), bool),
            intentions=np.zeros((T, E, int(plan) + n_svs, dim), f32),
            ids=np.zeros((T, E, n_svs), np.int64),
            sv_present=np.zeros((T, E, n_svs), bool),
            actions=np.zeros((T, E), np.int64),
            logprobs=np.zeros((T, E), f32),
            values=np.zeros((T, E), f32),
            rewards=np.zeros((T, E), f32),
            terminated=np.zeros((T, E), bool),
            truncated=np.zeros((T, E), bool),
            final_values=np.zeros((T, E), f32),
            decision=np.ones((T, E), bool),
            last_values=np.zeros(E, f32),
        )

    @classmethod
    def concat_envs(cls, parts: list[RolloutBuffer]) -> RolloutBuffer:
        """The rollouts of disjoint env slices (same ``T``, not finalised) as one buffer,
        envs in the order of ``parts``."""
        if len(parts) == 1:
            return parts[0]
        arrays = {}
        for f in dataclasses.fields(cls):
            values = [getattr(part, f.name) for part in parts]
            if any(v is None for v in values):
                if not all(v is None for v in values):
                    raise ValueError(f"{f.name} is set in some parts only")
                arrays[f.name] = None
            else:  # (T, E, ...) arrays; last_values is (E,)
                arrays[f.name] = np.concatenate(values, axis=0 if f.name == "last_values" else 1)
        return cls(**arrays)

    def finalize(self, gamma: float, gae_lambda: float) -> None:
        """Compute advantages, returns and prediction targets."""
        self.advantages, self.returns = compute_gae(
            self.rewards,
            self.values,
            self.terminated,
            self.truncated,
            self.final_values,
            self.last_values,
            gamma,
            gae_lambda,
            self.decision,
        )
        self.future, self.future_mask = prediction_targets(
            self.next_tables,
            self.ids,
            self.sv_present,
            self.terminated | self.truncated,
            self.hist.shape[-2],
        )


@dataclass
class EpisodeRecord:
    """One finished training episode."""

    env_index: int
    seed: int
    ret: float
    length: int
    outcome: str | None


@dataclass
class EnvState:
    """One training env between two rollouts: what a checkpoint keeps so that the env
    continues exactly (its episode mid-way, its seed stream, its histories).

    Plain picklable objects (copies, not shared with the collector that made them): they
    travel through the collector processes' pipes and Ray, and into the checkpoint.
    """

    env: Any
    """A deep copy of the env (:meth:`~intent_decision.learning.workers.EnvWorkers.snapshot`)."""
    seed_stream: TrainingSeeds
    """A copy of the env's training-seed stream, at its next seed."""
    seeds_used: int
    """Training seeds the env consumed so far (its current episode's included)."""
    episode_seed: int
    """Seed of the current episode (0 before the first)."""
    ep_return: float
    """Undiscounted return of the current episode so far."""
    ep_length: int
    """Steps of the current episode so far."""
    obs: np.ndarray | None
    """The env's current observation (None before its first reset)."""
    trajectory: TrajectoryBuffer
    """A copy of the env's trajectory buffer (the SV histories)."""
    phase: int
    """Steps since the env's last decision (held maneuvers)."""
    held: int
    """The maneuver the env holds."""
    check: PredictionShield | None
    """A copy of the env's plan check (``plan_features``), else None."""


class RolloutCollector:
    """Steps the training envs with the current model and fills :class:`RolloutBuffer` s.

    :param envs: the :class:`~intent_decision.learning.workers.EnvWorkers` it steps (in
        this process; closed by :meth:`close`).
    :param model: the :class:`IntentModel` (read only here).
    :param state_matrix_config: the scenario's state-matrix normalisation.
    :param run_seed: the run's seed (episode seeds from ``TrainingSeeds(run_seed, e)``).
    :param seeds_used: per env, training seeds already consumed (``--resume``).
    :param env_offset: index of ``envs``' first env among all the run's envs (a
        :class:`~intent_decision.learning.collectors.ParallelCollector` gives each process a
        slice): its seed stream and the ``env_index`` of its episodes.
    """

    def __init__(
        self,
        envs: EnvWorkers,
        model: IntentModel,
        state_matrix_config: StateMatrixConfig,
        run_seed: int,
        seeds_used: list[int] | None = None,
        env_offset: int = 0,
    ) -> None:
        self.envs = envs
        self.model = model
        self.sm_config = state_matrix_config
        self.n_envs = envs.num_envs
        self.env_offset = int(env_offset)
        cfg = model.config
        self.n_svs, self.horizon, self.dim = cfg.n_svs, cfg.horizon, cfg.intention_dim
        self.use_intentions = cfg.use_intentions
        # traced per-env inference (shares the model's parameters: sees every update)
        self.graphs = TracedGraphs(model, self.n_svs, 1)
        # all envs' steps in one call
        self.graphs_all = TracedGraphs(model, self.n_svs * self.n_envs, self.n_envs)
        self.seed_streams = [
            TrainingSeeds(run_seed, self.env_offset + e) for e in range(self.n_envs)
        ]
        self.seeds_used = [0] * self.n_envs
        for e, count in enumerate(seeds_used or []):
            for _ in range(count):
                self.seed_streams[e].next()
            self.seeds_used[e] = count
        self.buffers = [TrajectoryBuffer(self.horizon) for _ in range(self.n_envs)]
        self.episode_seed = [0] * self.n_envs
        self.ep_return = np.zeros(self.n_envs)
        self.ep_length = np.zeros(self.n_envs, np.int64)
        self.obs: np.ndarray | None = None
        self.decision_period = int(cfg.decision_period)
        self.phase = [0] * self.n_envs  # steps since env e's last decision
        self.held = [0] * self.n_envs  # the maneuver env e holds
        # plan_features: each env's prediction-based check of the candidate maneuvers
        self.checks: list[PredictionShield] | None = None
        if cfg.plan_features:
            scenario = envs.scenario_name()
            self.checks = [plan_checker(scenario, cfg) for _ in range(self.n_envs)]

    def _reset(self, e: int) -> None:
        """Reset env ``e`` with the next seed of its training-seed stream."""
        self.seeds_used[e] += 1
        seed = self.seed_streams[e].next()
        self.episode_seed[e] = seed
        obs = self.envs.reset(e, seed)
        if self.obs is None:
            self.obs = np.zeros((self.n_envs, *obs.shape), np.float32)
        self.obs[e] = obs
        self.buffers[e].reset()
        self.buffers[e].push(obs)
        if self.checks is not None:
            self.checks[e].reset()
        self.ep_return[e] = 0.0
        self.ep_length[e] = 0
        self.phase[e] = 0

    def _inputs(self, e: int, table: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(state (1+N, 7), hist (N, H, 6), mask (N, H), P (N, D))`` of env ``e``'s table
        (``buffers[e]`` must already hold it)."""
        hist, mask = self.buffers[e].sv_histories(table)
        state = state_matrix(table, self.sm_config)
        if self.checks is not None:
            p, plan = self._planned(range(e, e + 1), table[None], hist, mask)
            return state, hist, mask, with_plan(p[0], plan[0])
        if self.use_intentions:
            p, _ = self.graphs.predictor(torch.from_numpy(hist), torch.from_numpy(mask))
            p = p.numpy()
        else:
            p = np.zeros((self.n_svs, self.dim), np.float32)
        return state, hist, mask, p

    def _planned(
        self, envs: range, tables: np.ndarray, hist: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(P (k, N, D), plan features (k, N_PLAN))`` of the envs ``envs``: their SVs'
        intentions and decoded futures, and each env's check of the candidate maneuvers
        against those futures (``plan_features``); without the predictor P = 0 and the
        checks clear constant velocity alone."""
        k = len(envs)
        assert self.checks is not None
        if self.use_intentions:
            graphs = self._act_graphs(k)
            h = torch.from_numpy(hist.reshape(-1, self.horizon, 6))
            m = torch.from_numpy(mask.reshape(-1, self.horizon))
            p_t, ref = graphs.predictor(h, m)
            p = p_t.numpy().reshape(k, self.n_svs, self.dim)
            xy = [None] * k  # a check on constant velocity alone reads no decoded future
            if self.model.config.plan_predictions != "cv":
                xy = graphs.decode_xy(p_t, ref, latest_sample(self.model.decoder, h, m))
                xy = xy.numpy().reshape(k, self.n_svs, self.horizon, 2)
        else:  # no predictor
            p, xy = np.zeros((k, self.n_svs, self.dim), np.float32), [None] * k
        plan = np.stack([self.checks[e].clearances(tables[i], xy[i]) for i, e in enumerate(envs)])
        return p, plan

    def _value(self, e: int, table: np.ndarray) -> float:
        state, _, _, p = self._inputs(e, table)
        _, value = self.graphs.actor_critic(
            torch.from_numpy(state)[None], torch.from_numpy(p)[None]
        )
        return float(value[0])

    def _act(self, buf: RolloutBuffer, t: int, u: torch.Tensor) -> None:
        """Record ``S_t, P_t`` of every env, sample their ``a_t ~ π(·|S_t, P_t)`` by the
        inverse CDF at ``u`` (this step's uniforms; predictor, actor and sampling in one
        traced call) and step the envs. (``V(S_t)`` is computed for the whole rollout at
        once at its end.)"""
        envs = range(self.n_envs)
        k = self.n_envs
        tables = self.obs.copy()
        hm = [self.buffers[e].sv_histories(tables[i]) for i, e in enumerate(envs)]
        hist = np.stack([h for h, _ in hm])
        mask = np.stack([m for _, m in hm])
        states = state_matrix(tables, self.sm_config)
        if self.checks is not None:  # predictor and decoder, the checks, then the actor
            p_sv, plan = self._planned(envs, tables, hist, mask)
            p = torch.from_numpy(with_plan(p_sv, plan))
            action, logp = sample_maneuver(self.model.actor(torch.from_numpy(states), p), u)
        else:
            p, action, logp = self._act_graphs(k).act(
                torch.from_numpy(hist.reshape(-1, *hist.shape[2:])),
                torch.from_numpy(mask.reshape(-1, mask.shape[-1])),
                torch.from_numpy(states),
                u,
            )
        actions = action.tolist()
        for i, e in enumerate(envs):  # held maneuvers (decision_period > 1)
            buf.decision[t, e] = self.phase[e] == 0
            if self.phase[e] == 0:
                self.held[e] = actions[i]
            else:
                actions[i] = self.held[e]
            self.phase[e] = (self.phase[e] + 1) % self.decision_period
            if self.checks is not None:
                self.checks[e].follow(actions[i])
        for e, action in enumerate(actions):
            self.envs.step_async(e, action)
        buf.tables[t], buf.states[t] = tables, states
        buf.hist[t], buf.hist_mask[t] = hist, mask
        buf.intentions[t] = p.numpy().reshape(k, buf.intentions.shape[2], -1)
        buf.ids[t] = tables[:, 1:, ID].astype(np.int64)
        buf.sv_present[t] = tables[:, 1:, PRESENCE] > 0.5
        buf.actions[t], buf.logprobs[t] = actions, logp.numpy()

    def _receive(self, buf: RolloutBuffer, t: int, e: int, episodes: list[EpisodeRecord]) -> None:
        """Store the result of env ``e``'s step ``t``; reset it if the episode ended."""
        obs, reward, term, trunc, outcome = self.envs.step_wait(e)
        trunc = trunc and not term
        buf.rewards[t, e], buf.terminated[t, e], buf.truncated[t, e] = reward, term, trunc
        buf.next_tables[t, e] = obs
        self.ep_return[e] += reward
        self.ep_length[e] += 1
        self.obs[e] = obs
        self.buffers[e].push(obs)
        if trunc:  # bootstrap from V(final obs)
            buf.final_values[t, e] = self._value(e, obs)
        if term or trunc:
            if outcome is None and trunc:
                outcome = "timeout"
            episodes.append(
                EpisodeRecord(
                    self.env_offset + e,
                    self.episode_seed[e],
                    float(self.ep_return[e]),
                    int(self.ep_length[e]),
                    None if outcome is None else str(outcome),
                )
            )
            self._reset(e)

    def _act_graphs(self, k: int) -> TracedGraphs:
        """The graphs that act for ``k`` envs at once (1, or all of them)."""
        return self.graphs if k == 1 else self.graphs_all

    def prepare(self) -> None:
        """Trace the inference graphs :meth:`collect` uses now, not in its first steps."""
        self._act_graphs(self.n_envs).prepare("act")
        self.graphs.prepare("actor_critic")  # V(final obs), one env at a time

    def close(self) -> None:
        """Close the envs."""
        self.envs.close()

    def env_states(self) -> list[EnvState]:
        """Every env's :class:`EnvState` now (between rollouts), copied: collecting on
        does not change them."""
        return [self._env_state(e) for e in range(self.n_envs)]

    def _env_state(self, e: int) -> EnvState:
        return EnvState(
            env=self.envs.snapshot(e),
            seed_stream=copy.deepcopy(self.seed_streams[e]),
            seeds_used=int(self.seeds_used[e]),
            episode_seed=int(self.episode_seed[e]),
            ep_return=float(self.ep_return[e]),
            ep_length=int(self.ep_length[e]),
            obs=None if self.obs is None else self.obs[e].copy(),
            trajectory=copy.deepcopy(self.buffers[e]),
            phase=int(self.phase[e]),
            held=int(self.held[e]),
            check=None if self.checks is None else copy.deepcopy(self.checks[e]),
        )

    def load_env_states(self, states: Sequence[EnvState]) -> None:
        """Continue every env from its :class:`EnvState` (one per env of this collector,
        in order; taken over as they are: pass copies to load the same states twice).

        :raises ValueError: for another number of envs, a plan check where the model has
            none (or none where it has one), or only some envs started.
        """
        if len(states) != self.n_envs:
            raise ValueError(f"{len(states)} env states for {self.n_envs} envs")
        if any((s.check is None) != (self.checks is None) for s in states):
            raise ValueError("the env states' plan checks do not match the model's")
        started = [s.obs is not None for s in states]
        if any(started) and not all(started):
            raise ValueError("env states of started and unstarted envs mixed")
        self.obs = np.stack([s.obs for s in states]).astype(np.float32) if all(started) else None
        for e, state in enumerate(states):
            self._load_env_state(e, state)

    def _load_env_state(self, e: int, state: EnvState) -> None:
        self.envs.restore(e, state.env)
        self.seed_streams[e] = state.seed_stream
        self.seeds_used[e] = int(state.seeds_used)
        self.episode_seed[e] = int(state.episode_seed)
        self.ep_return[e] = float(state.ep_return)
        self.ep_length[e] = int(state.ep_length)
        self.buffers[e] = state.trajectory
        self.phase[e], self.held[e] = int(state.phase), int(state.held)
        if self.checks is not None:
            assert state.check is not None
            self.checks[e] = state.check

    @torch.inference_mode()
    def collect(
        self, n_steps: int, uniforms: torch.Tensor | None = None
    ) -> tuple[RolloutBuffer, list[EpisodeRecord]]:
        """Run ``n_steps`` steps in every env; returns the (unfinalised) buffer and the
        episodes that ended.

        :param uniforms: ``(n_steps, n_envs)`` ``U(0, 1)`` draws that sample the actions
            (inverse CDF); drawn here from torch's global generator if not given. Drawn
            for the whole rollout at once, so every split of the envs between processes
            samples the same actions from the same probabilities.

        Every step, one traced call gives all the envs' actions, then the envs step and
        their results are stored. (Parallelism comes from several collectors in
        several processes, each over its slice of the run's envs: see
        :mod:`~intent_decision.learning.collectors`.) Every split gives the same actions,
        rewards and episode ends; intentions and log-probabilities agree to float32
        rounding (batched matmuls may round differently).
        """
        if uniforms is None:
            uniforms = torch.rand(n_steps, self.n_envs)
        if tuple(uniforms.shape) != (n_steps, self.n_envs):
            raise ValueError(f"uniforms must be ({n_steps}, {self.n_envs}), got {uniforms.shape}")
        if self.obs is None:
            for e in range(self.n_envs):
                self._reset(e)
        buf = RolloutBuffer.allocate(
            n_steps, self.n_envs, self.n_svs, self.horizon, self.dim, self.checks is not None
        )
        episodes: list[EpisodeRecord] = []
        for t in range(n_steps):
            if t > 0:
                for e in range(self.n_envs):
                    self._receive(buf, t - 1, e, episodes)
            self._act(buf, t, uniforms[t])
        for e in range(self.n_envs):
            self._receive(buf, n_steps - 1, e, episodes)
        # V(S_t) of every step in one batched critic pass (same parameters as during
        # the steps: nothing is updated while collecting)
        n = n_steps * self.n_envs
        buf.values[:] = (
            self.model.value(
                torch.from_numpy(buf.states.reshape(n, *buf.states.shape[2:])),
                torch.from_numpy(buf.intentions.reshape(n, *buf.intentions.shape[2:])),
            )
            .reshape(n_steps, self.n_envs)
            .numpy()
        )
        buf.last_values = np.array(
            [self._value(e, self.obs[e]) for e in range(self.n_envs)], np.float32
        )
        return buf, episodes
