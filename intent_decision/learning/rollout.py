"""Rollout collection for joint PPO: vectorised envs, storage, GAE, prediction targets.

Autoreset. The envs run in a ``gymnasium.vector.AsyncVectorEnv`` (``SyncVectorEnv`` for
one env) with ``autoreset_mode=AutoresetMode.DISABLED``: when a sub-env ends (terminated
or truncated) its ``step`` returns the *final* observation and the collector resets just
that env with ``reset(seed=..., options={"reset_mask": ...})`` and the next seed of its
:class:`~intent_decision.seeding.TrainingSeeds` stream. So every episode starts from a
training seed (>= 1_000_000), no transition ever spans an episode boundary, and no step
is wasted on Gymnasium 1.x's default NEXT_STEP autoreset (where the step after a done
returns the reset obs with reward 0 and ignores the action). Truncation (timeout)
bootstraps with ``V(final obs)`` (the final obs is pushed into the env's trajectory
buffer to get its intentions first); termination (success, collision, off-road) does
not.

Storage (``T = n_steps`` per env, ``E = n_envs``, ``N`` SV rows, ``H`` horizon, ``D``
intention width), all numpy, see :class:`RolloutBuffer`.

Prediction targets (:func:`prediction_targets`): for the SV with id ``i`` in row ``j`` at
step ``t`` of env ``e``, the target sample ``k`` (1..H) is the kinematics of the same id
in the table observed at ``t + k`` of the same env and episode, i.e. ``next_tables[t+k-1]``
(the observation returned by step ``t+k-1``, the final obs at an episode end). It is
masked if the id is not among that table's SV rows (vehicle left the N nearest / the
scene), if an episode ended at a step in ``[t, t+k-2]``, or if ``t+k-1`` is past the end
of the rollout (so the targets of the last H steps are partial).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.features.vehicle_table import ID, KINEMATICS, PRESENCE
from intent_decision.models.networks import IntentModel
from intent_decision.seeding import TrainingSeeds

EnvFactory = Callable[[], gymnasium.Env]


def scenario_env_factory(scenario: str, **overrides: Any) -> EnvFactory:
    """A picklable factory for :func:`intent_decision.scenarios.make_env`."""
    import functools

    from intent_decision.scenarios import make_env

    return functools.partial(make_env, scenario, None, **overrides)


def make_vector_env(factory: EnvFactory, n_envs: int, asynchronous: bool = True):
    """Vector env with autoreset disabled (the collector resets with training seeds)."""
    fns = [factory] * n_envs
    if asynchronous and n_envs > 1:
        return AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED)
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED)


@dataclass
class RolloutBuffer:
    """One rollout, arrays shaped ``(T, E, ...)``."""

    tables: np.ndarray  # (T, E, 1+N, 8) observed vehicle table at t
    next_tables: np.ndarray  # (T, E, 1+N, 8) table returned by step t (final obs at an end)
    states: np.ndarray  # (T, E, 1+N, 7) state matrix S_t
    hist: np.ndarray  # (T, E, N, H, 6) SV histories (world frame) at t
    hist_mask: np.ndarray  # (T, E, N, H) bool
    intentions: np.ndarray  # (T, E, N, D) P_t used by the policy (detached)
    ids: np.ndarray  # (T, E, N) int64 SV ids (rows 1..N)
    sv_present: np.ndarray  # (T, E, N) bool
    actions: np.ndarray  # (T, E) int64
    logprobs: np.ndarray  # (T, E) float32
    values: np.ndarray  # (T, E) float32
    rewards: np.ndarray  # (T, E) float32
    terminated: np.ndarray  # (T, E) bool
    truncated: np.ndarray  # (T, E) bool
    final_values: np.ndarray  # (T, E) V(final obs) where truncated, else 0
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
    def allocate(cls, T: int, E: int, n_svs: int, horizon: int, dim: int) -> RolloutBuffer:
        f32 = np.float32
        return cls(
            tables=np.zeros((T, E, 1 + n_svs, 8), f32),
            next_tables=np.zeros((T, E, 1 + n_svs, 8), f32),
            states=np.zeros((T, E, 1 + n_svs, 7), f32),
            hist=np.zeros((T, E, n_svs, horizon, 6), f32),
            hist_mask=np.zeros((T, E, n_svs, horizon), bool),
            intentions=np.zeros((T, E, n_svs, dim), f32),
            ids=np.zeros((T, E, n_svs), np.int64),
            sv_present=np.zeros((T, E, n_svs), bool),
            actions=np.zeros((T, E), np.int64),
            logprobs=np.zeros((T, E), f32),
            values=np.zeros((T, E), f32),
            rewards=np.zeros((T, E), f32),
            terminated=np.zeros((T, E), bool),
            truncated=np.zeros((T, E), bool),
            final_values=np.zeros((T, E), f32),
            last_values=np.zeros(E, f32),
        )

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
        )
        self.future, self.future_mask = prediction_targets(
            self.next_tables,
            self.ids,
            self.sv_present,
            self.terminated | self.truncated,
            self.hist.shape[-2],
        )


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    final_values: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(λ) over ``(T, E)`` arrays with correct episode ends.

    ``V_next(t)`` is ``values[t+1]`` (``last_values`` after the last step) inside an
    episode, ``final_values[t]`` (V of the final obs) where step t truncated, and 0 where
    it terminated; the λ-recursion is cut at every episode end::

        δ_t = r_t + γ V_next(t) − V(s_t)
        A_t = δ_t + γ λ (1 − done_t) A_{t+1}

    :return: ``(advantages, returns = advantages + values)`` float32.
    """
    T = rewards.shape[0]
    done = terminated | truncated
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in reversed(range(T)):
        nxt = last_values if t == T - 1 else values[t + 1]
        v_next = np.where(terminated[t], 0.0, np.where(truncated[t], final_values[t], nxt))
        delta = rewards[t] + gamma * v_next - values[t]
        last = delta + gamma * gae_lambda * (~done[t]) * last
        adv[t] = last
    adv32 = adv.astype(np.float32)
    return adv32, (adv + values).astype(np.float32)


def prediction_targets(
    next_tables: np.ndarray,
    ids: np.ndarray,
    present: np.ndarray,
    dones: np.ndarray,
    horizon: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Future kinematics ``(T, E, N, H, 6)`` and mask ``(T, E, N, H)`` (see module doc)."""
    T, E = dones.shape
    N = ids.shape[2]
    fut = np.zeros((T, E, N, horizon, 6), np.float32)
    fmask = np.zeros((T, E, N, horizon), bool)
    # cum[t] = number of episode ends in steps 0..t-1
    cum = np.concatenate([np.zeros((1, E), np.int64), np.cumsum(dones, axis=0)], axis=0)
    t_idx = np.arange(T)
    for k in range(1, horizon + 1):
        src = t_idx + k - 1
        in_range = src < T
        srcc = np.minimum(src, T - 1)
        # no episode end in steps t .. t+k-2
        same_ep = (cum[np.minimum(t_idx + k - 1, T)] - cum[t_idx]) == 0  # (T, E)
        cand = next_tables[srcc]  # (T, E, 1+N, 8)
        c_ids = cand[:, :, 1:, ID].astype(np.int64)  # (T, E, N)
        c_pres = cand[:, :, 1:, PRESENCE] > 0.5
        eq = (ids[:, :, :, None] == c_ids[:, :, None, :]) & c_pres[:, :, None, :]
        found = eq.any(-1) & present & (in_range[:, None] & same_ep)[:, :, None]
        j = eq.argmax(-1)  # (T, E, N)
        kin = np.take_along_axis(cand[:, :, 1:, KINEMATICS], j[..., None], axis=2)
        fut[:, :, :, k - 1] = np.where(found[..., None], kin, 0.0)
        fmask[:, :, :, k - 1] = found
    return fut, fmask


@dataclass
class EpisodeRecord:
    """One finished training episode."""

    env_index: int
    seed: int
    ret: float
    length: int
    outcome: str | None


def _info_item(info: dict, key: str, e: int) -> Any:
    if key not in info:
        return None
    present = info.get("_" + key)
    if present is not None and not bool(np.asarray(present)[e]):
        return None
    return np.asarray(info[key], dtype=object)[e]


class RolloutCollector:
    """Steps the vector env with the current model and fills :class:`RolloutBuffer` s.

    :param envs: a vector env from :func:`make_vector_env` (autoreset disabled).
    :param model: the :class:`IntentModel` (read only here).
    :param state_matrix_config: the scenario's state-matrix normalisation.
    :param run_seed: the run's seed (episode seeds from ``TrainingSeeds(run_seed, e)``).
    :param seeds_used: per env, training seeds already consumed (``--resume``).
    """

    def __init__(
        self,
        envs,
        model: IntentModel,
        state_matrix_config: StateMatrixConfig,
        run_seed: int,
        seeds_used: list[int] | None = None,
    ) -> None:
        self.envs = envs
        self.model = model
        self.sm_config = state_matrix_config
        self.n_envs = envs.num_envs
        cfg = model.config
        self.n_svs, self.horizon, self.dim = cfg.n_svs, cfg.horizon, cfg.intention_dim
        self.use_intentions = cfg.use_intentions
        self.seed_streams = [TrainingSeeds(run_seed, e) for e in range(self.n_envs)]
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

    def _next_seed(self, e: int) -> int:
        self.seeds_used[e] += 1
        seed = self.seed_streams[e].next()
        self.episode_seed[e] = seed
        return seed

    def _reset(self, mask: np.ndarray) -> None:
        seeds = [self._next_seed(e) if mask[e] else None for e in range(self.n_envs)]
        if mask.all():
            obs, _ = self.envs.reset(seed=seeds)
        else:
            obs, _ = self.envs.reset(seed=seeds, options={"reset_mask": mask})
        obs = np.asarray(obs, dtype=np.float32)
        if self.obs is None:
            self.obs = obs.copy()
        for e in np.flatnonzero(mask):
            self.obs[e] = obs[e]
            self.buffers[e].reset()
            self.buffers[e].push(self.obs[e])
            self.ep_return[e] = 0.0
            self.ep_length[e] = 0

    def _policy_inputs(self, tables: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """State matrices ``(E, 1+N, 7)``, histories and masks for the current obs."""
        hs, ms = zip(*(b.sv_histories(t) for b, t in zip(self.buffers, tables)), strict=True)
        return state_matrix(tables, self.sm_config), np.stack(hs), np.stack(ms)

    @torch.inference_mode()
    def _intentions(self, hist: np.ndarray, mask: np.ndarray) -> np.ndarray:
        E = hist.shape[0]
        if not self.use_intentions:
            return np.zeros((E, self.n_svs, self.dim), np.float32)
        p, _ = self.model.predictor.from_history(
            torch.from_numpy(hist.reshape(E * self.n_svs, self.horizon, 6)),
            torch.from_numpy(mask.reshape(E * self.n_svs, self.horizon)),
        )
        return p.reshape(E, self.n_svs, self.dim).numpy()

    @torch.inference_mode()
    def collect(self, n_steps: int) -> tuple[RolloutBuffer, list[EpisodeRecord]]:
        """Run ``n_steps`` steps in every env; returns the (unfinalised) buffer and the
        episodes that ended."""
        if self.obs is None:
            self._reset(np.ones(self.n_envs, bool))
        buf = RolloutBuffer.allocate(n_steps, self.n_envs, self.n_svs, self.horizon, self.dim)
        episodes: list[EpisodeRecord] = []
        for t in range(n_steps):
            tables = self.obs.copy()
            states, hist, mask = self._policy_inputs(tables)
            intentions = self._intentions(hist, mask)
            logits, values = self.model.logits_and_value(
                torch.from_numpy(states), torch.from_numpy(intentions)
            )
            logp_all = torch.log_softmax(logits, dim=-1)
            action = torch.multinomial(logp_all.exp(), 1)  # (E, 1): a_t ~ π(·|S_t, P_t)
            buf.tables[t], buf.states[t], buf.hist[t], buf.hist_mask[t] = tables, states, hist, mask
            buf.intentions[t] = intentions
            buf.ids[t] = tables[:, 1:, ID].astype(np.int64)
            buf.sv_present[t] = tables[:, 1:, PRESENCE] > 0.5
            buf.actions[t] = action[:, 0].numpy()
            buf.logprobs[t] = logp_all.gather(1, action)[:, 0].numpy()
            buf.values[t] = values.numpy()

            obs, reward, term, trunc, info = self.envs.step(buf.actions[t])
            obs = np.asarray(obs, dtype=np.float32)
            term, trunc = np.asarray(term, bool), np.asarray(trunc, bool) & ~np.asarray(term, bool)
            buf.rewards[t], buf.terminated[t], buf.truncated[t] = reward, term, trunc
            buf.next_tables[t] = obs
            self.ep_return += reward
            self.ep_length += 1
            done = term | trunc
            self.obs[:] = obs
            for e in range(self.n_envs):
                self.buffers[e].push(obs[e])
            if trunc.any():  # bootstrap from V(final obs)
                st, h, m = self._policy_inputs(obs)
                p = self._intentions(h, m)
                v = self.model.value(torch.from_numpy(st), torch.from_numpy(p)).numpy()
                buf.final_values[t] = np.where(trunc, v, 0.0)
            for e in np.flatnonzero(done):
                outcome = _info_item(info, "outcome", e)
                if outcome is None and trunc[e]:
                    outcome = "timeout"
                episodes.append(
                    EpisodeRecord(
                        e,
                        self.episode_seed[e],
                        float(self.ep_return[e]),
                        int(self.ep_length[e]),
                        None if outcome is None else str(outcome),
                    )
                )
            if done.any():
                self._reset(done)
        states, hist, mask = self._policy_inputs(self.obs)
        p = self._intentions(hist, mask)
        buf.last_values = self.model.value(torch.from_numpy(states), torch.from_numpy(p)).numpy()
        return buf, episodes
