"""What the multi-process collectors share (:class:`SlicedCollector`): the run's envs in
contiguous slices (:func:`env_slices`), the first collected in the learner's process, each
other one elsewhere: a forked process in the ``collectors`` env layout
(:class:`~intent_decision.learning.collectors.ParallelCollector`), a Ray actor in the
``ray`` layout (:class:`~intent_decision.learning.ray_collectors.RayCollector`).

The action-sampling uniforms of a rollout are drawn here, in the learner, for all envs
(``torch.rand(n_steps, n_envs)``), and each slice gets its columns, so every split of the
envs samples the same actions from the same probabilities. Checkpoints gather every
env's :class:`~intent_decision.learning.rollout.EnvState` in env order
(:meth:`SlicedCollector.env_states`) and hand each slice its own back
(:meth:`SlicedCollector.load_env_states`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.learning.rollout import (
    EnvState,
    EpisodeRecord,
    RolloutBuffer,
    RolloutCollector,
)
from intent_decision.learning.workers import EnvFactory, EnvWorkers
from intent_decision.models.networks import IntentModel


def env_slices(n_envs: int, processes: int) -> list[range]:
    """``n_envs`` env indices in ``processes`` contiguous slices, sizes differing by at
    most one (the first slices the larger)."""
    processes = max(1, min(int(processes), int(n_envs)))
    bounds = np.linspace(0, n_envs, processes + 1).round().astype(int)
    sizes = sorted(np.diff(bounds).tolist(), reverse=True)
    starts = np.concatenate([[0], np.cumsum(sizes)]).tolist()
    return [range(starts[i], starts[i + 1]) for i in range(processes)]


class SlicedCollector:
    """What the multi-process collectors share: the run's envs in contiguous
    :attr:`slices`, the first collected here by a
    :class:`~intent_decision.learning.rollout.RolloutCollector` of this process's own,
    each other one elsewhere (a forked process, a Ray actor: :meth:`_send` starts its
    rollout, :meth:`_receive` returns every remote slice's ``(buffer, episodes,
    seeds_used)`` in slice order).

    Same interface as :class:`~intent_decision.learning.rollout.RolloutCollector`:
    :meth:`collect`, :attr:`seeds_used`, :meth:`env_states`, :meth:`load_env_states`,
    :meth:`close`.
    """

    n_envs: int
    slices: list[range]
    seeds_used: list[int]
    _local: RolloutCollector | None = None

    def _start_local(
        self,
        factory: EnvFactory,
        model: IntentModel,
        state_matrix_config: StateMatrixConfig,
        run_seed: int,
    ) -> None:
        """The collector of the first slice, in this process, its graphs traced."""
        first = self.slices[0]
        self._local = RolloutCollector(
            EnvWorkers(factory, len(first)),
            model,
            state_matrix_config,
            run_seed,
            self.seeds_used[first.start : first.stop],
        )
        self._local.prepare()

    def _send(self, n_steps: int, uniforms: torch.Tensor) -> None:
        raise NotImplementedError

    def _receive(self) -> list[tuple[RolloutBuffer, list[EpisodeRecord], list[int]]]:
        raise NotImplementedError

    def _remote_env_states(self) -> list[list[EnvState]]:
        """Every remote slice's env states, in slice order."""
        raise NotImplementedError

    def _load_remote_env_states(self, states: list[list[EnvState]]) -> None:
        """Hand every remote slice its env states (slice order)."""
        raise NotImplementedError

    def env_states(self) -> list[EnvState]:
        """Every env's state between rollouts (env order), for a checkpoint."""
        assert self._local is not None
        states = self._local.env_states()
        for part in self._remote_env_states():
            states.extend(part)
        return states

    def load_env_states(self, states: Sequence[EnvState]) -> None:
        """Continue every env from its state (one per env of the run, in env order;
        the slices need not be those that saved them).

        :raises ValueError: for another number of envs (or as
            :meth:`~intent_decision.learning.rollout.RolloutCollector.load_env_states`).
        """
        if len(states) != self.n_envs:
            raise ValueError(f"{len(states)} env states for {self.n_envs} envs")
        states = list(states)
        first = self.slices[0]
        assert self._local is not None
        self._local.load_env_states(states[first.start : first.stop])
        self._load_remote_env_states([states[sl.start : sl.stop] for sl in self.slices[1:]])
        self.seeds_used = [int(s.seeds_used) for s in states]

    def collect(self, n_steps: int) -> tuple[RolloutBuffer, list[EpisodeRecord]]:
        """``n_steps`` steps of every env: the slices' rollouts as one buffer, and the
        episodes that ended (the learner's slice first)."""
        uniforms = torch.rand(n_steps, self.n_envs)
        self._send(n_steps, uniforms)
        first = self.slices[0]
        assert self._local is not None
        buf, episodes = self._local.collect(n_steps, uniforms[:, first.start : first.stop])
        parts, seeds = [buf], list(self._local.seeds_used)
        for part, part_episodes, part_seeds in self._receive():
            parts.append(part)
            episodes.extend(part_episodes)
            seeds.extend(part_seeds)
        self.seeds_used = seeds
        return RolloutBuffer.concat_envs(parts), episodes

    def _close_local(self) -> None:
        if self._local is not None:
            self._local.close()
            self._local = None
