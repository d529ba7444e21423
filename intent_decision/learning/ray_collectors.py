"""Rollout collection by Ray actors (the ``ray`` env layout): one training run's envs
stepped on the cores of several machines.

The run's envs are split into contiguous slices as in the ``collectors`` layout
(:func:`~intent_decision.learning.sliced_collector.env_slices`): the learner's process collects
the first slice with a :class:`~intent_decision.learning.rollout.RolloutCollector` of its
own, and each other slice is collected by a Ray actor holding its envs (in-process), a
copy of the model and a :class:`~intent_decision.learning.rollout.RolloutCollector` over
them. Before every rollout the learner sends the model's ``state_dict`` (one object in
Ray's object store, read by every actor) and each actor loads it into its copy in place,
so every slice acts with the current weights, as Algorithm 1 wants.

Same rollout as the ``collectors`` layout: each env keeps its seed stream and
``env_index`` (``env_offset``), and the action-sampling uniforms are drawn in the learner
for all envs and the whole rollout (``torch.rand(n_steps, n_envs)``, as
:class:`~intent_decision.learning.collectors.ParallelCollector` draws them), then handed
to each slice. Only float32 rounding of batched matmuls can differ from another split.
Checkpoints gather and restore every env's state through the actors as the
``collectors`` layout does through its processes
(:meth:`~intent_decision.learning.sliced_collector.SlicedCollector.env_states`).

Ray is imported here only, when the layout is used. Outside a Ray task or driver, the
collector connects (``ray.init()``: the cluster of ``RAY_ADDRESS`` if set, else one
started on this machine by ``ray start``, else a new local one) and disconnects on
:meth:`RayCollector.close`. The number of slices is
``min(n_envs, 1 + free CPUs of the cluster)`` unless ``actors`` says otherwise; every actor
declares one CPU.
"""

from __future__ import annotations

import contextlib
import copy
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.learning.collector_inputs import CollectorInputs
from intent_decision.learning.rollout import (
    EnvState,
    EpisodeRecord,
    RolloutBuffer,
    RolloutCollector,
)
from intent_decision.learning.sliced_collector import SlicedCollector, env_slices
from intent_decision.learning.workers import EnvFactory, EnvWorkers
from intent_decision.models.networks import IntentModel, ModelConfig


class SliceCollector:
    """What one Ray actor runs: its slice of the envs (in-process), a copy of the model and
    a :class:`~intent_decision.learning.rollout.RolloutCollector` over them.

    :param factory: builds one env (picklable).
    :param model_config: the learner's model config (the copy is built from it).
    :param envs: the slice: indices of this actor's envs among the run's.
    """

    def __init__(
        self,
        factory: EnvFactory,
        model_config: ModelConfig,
        state_matrix_config: StateMatrixConfig,
        run_seed: int,
        seeds_used: list[int],
        envs: range,
    ) -> None:
        torch.set_num_threads(1)
        self.model = IntentModel(model_config).eval()
        self.envs = EnvWorkers(factory, len(envs))
        try:
            self.collector = RolloutCollector(
                self.envs, self.model, state_matrix_config, run_seed, seeds_used, envs.start
            )
            self.collector.prepare()
        except BaseException:
            self.envs.close()
            raise

    def ready(self) -> bool:
        """True once the envs are built and the graphs traced (a call to wait on)."""
        return True

    def collect(
        self, state: dict[str, torch.Tensor], n_steps: int, uniforms: np.ndarray
    ) -> tuple[RolloutBuffer, list[EpisodeRecord], list[int]]:
        """Load the learner's weights in place, then collect ``n_steps`` of the slice."""
        with torch.no_grad():
            self.model.load_state_dict(state)
        buf, episodes = self.collector.collect(n_steps, torch.from_numpy(uniforms))
        return buf, episodes, list(self.collector.seeds_used)

    def env_states(self) -> list[EnvState]:
        """The slice's env states (for the learner's checkpoint)."""
        return self.collector.env_states()

    def load_env_states(self, states: list[EnvState]) -> None:
        """Continue the slice's envs from ``states`` (``--resume``): copies, since Ray
        hands over the arrays read-only (zero-copy from its object store)."""
        self.collector.load_env_states(copy.deepcopy(states))

    def close(self) -> None:
        """Close the envs."""
        self.collector.close()


def free_cpus() -> int:
    """CPUs of the running Ray cluster not held by a task or actor now."""
    import ray

    return int(ray.available_resources().get("CPU", 0))


@dataclass(eq=False, repr=False)
class RayCollector(CollectorInputs, SlicedCollector):
    """The run's ``n_envs`` envs collected by the learner (the first slice) and Ray actors
    (the others), each stepping its slice with the current weights (see module doc).

    The arguments: those of :class:`~intent_decision.learning.collector_inputs.
    CollectorInputs`, then ``actors``.
    """

    actors: int | None = None
    """How many actors (default: one per free CPU of the cluster, at most one per env
    beyond the learner's); with 0, everything runs in this process."""

    def __post_init__(self) -> None:
        import ray

        super().__post_init__()
        self._own_ray = False
        if not ray.is_initialized():
            if not os.environ.get("RAY_ADDRESS"):
                os.environ.setdefault("RAY_AUTH_MODE", "disabled")
            ray.init(include_dashboard=False, log_to_driver=False)
            self._own_ray = True
        actors = free_cpus() if self.actors is None else self.actors
        self.slices = env_slices(self.n_envs, 1 + max(0, int(actors)))
        seeds = self.seeds_used
        self._actors: list[Any] = []
        self._pending: list[Any] = []
        try:
            remote = ray.remote(num_cpus=1, max_restarts=0)(SliceCollector)
            self._actors = [
                remote.remote(
                    self.factory,
                    self.model.config,
                    self.state_matrix_config,
                    self.run_seed,
                    seeds[sl.start : sl.stop],
                    sl,
                )
                for sl in self.slices[1:]
            ]
            self._start_local(self.factory, self.model, self.state_matrix_config, self.run_seed)
            ray.get([actor.ready.remote() for actor in self._actors])  # or the error raised
        except BaseException:
            self.close()
            raise

    def _send(self, n_steps: int, uniforms: torch.Tensor) -> None:
        import ray

        self._pending = []
        if self._actors:
            state = ray.put(self.model.state_dict())
            self._pending = [
                actor.collect.remote(state, n_steps, uniforms[:, sl.start : sl.stop].numpy().copy())
                for actor, sl in zip(self._actors, self.slices[1:], strict=True)
            ]

    def _receive(self) -> list[tuple[RolloutBuffer, list[EpisodeRecord], list[int]]]:
        import ray

        pending, self._pending = self._pending, []
        return ray.get(pending)

    def _remote_env_states(self) -> list[list[EnvState]]:
        import ray

        return ray.get([actor.env_states.remote() for actor in self._actors])

    def _load_remote_env_states(self, states: list[list[EnvState]]) -> None:
        import ray

        ray.get(
            [
                actor.load_env_states.remote(part)
                for actor, part in zip(self._actors, states, strict=True)
            ]
        )

    def close(self) -> None:
        """Close every slice's envs, end the actors (and the Ray this collector started)."""
        import ray

        self._close_local()
        if self._actors:
            # an actor that died has nothing left to close
            with contextlib.suppress(Exception):
                ray.get([actor.close.remote() for actor in self._actors], timeout=30)
            for actor in self._actors:
                ray.kill(actor)
            self._actors = []
        if self._own_ray:
            ray.shutdown()
            self._own_ray = False
