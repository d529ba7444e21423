"""Rollout collection in several processes, each stepping its envs *and* running their
inference (the ``collectors`` env layout, the default).

The run's envs are split into contiguous slices, one per process (``min(n_envs, cores)``
processes): the learner's process collects the first slice with a
:class:`~intent_decision.learning.rollout.RolloutCollector` of its own, and each forked
collector process (a :class:`~intent_decision.learning.workers.ForkedWorker`) collects
another slice with another. The model's parameters are moved to shared memory (in
place) before the fork, so every process acts with the current predictor and policy:
the optimizers' in-place steps in the learner (and in the predictor's subprocess) are
what the next rollout's inference reads, as Algorithm 1 wants. Nothing is updated while
collecting.

Same rollout as one process would collect: each env keeps its seed stream and
``env_index`` (``env_offset``), and the action-sampling uniforms are drawn in the
learner for all envs and the whole rollout, then handed to each slice. Only float32
rounding of batched matmuls can differ from another split.

Checkpoints: :meth:`~intent_decision.learning.sliced_collector.SlicedCollector.env_states`
gathers every env's :class:`~intent_decision.learning.rollout.EnvState` from the
processes (env order), and
:meth:`~intent_decision.learning.sliced_collector.SlicedCollector.load_env_states` hands
each process those of its slice, so a resumed run continues every env where it stood. The
collector processes draw no random numbers of their own (the uniforms come from the
learner, an env's randomness is its own ``np_random``, inside its state).

:func:`make_collector` builds the collector of a run's env layout: a
:class:`ParallelCollector` here, or a
:class:`~intent_decision.learning.ray_collectors.RayCollector` (the ``ray`` layout; Ray
itself is imported only once one is built). What both share, the slices and the
learner's own slice, is :mod:`~intent_decision.learning.sliced_collector`.
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.learning.collector_inputs import CollectorInputs
from intent_decision.learning.config import check_env_layout
from intent_decision.learning.ray_collectors import RayCollector
from intent_decision.learning.rollout import (
    EnvState,
    EpisodeRecord,
    RolloutBuffer,
    RolloutCollector,
)
from intent_decision.learning.sliced_collector import SlicedCollector, env_slices
from intent_decision.learning.workers import EnvFactory, EnvWorkers, ForkedWorker, Handler
from intent_decision.models.networks import IntentModel


def _setup(
    factory: EnvFactory,
    model: IntentModel,
    sm_config: StateMatrixConfig,
    run_seed: int,
    seeds_used: list[int],
    envs: range,
) -> tuple[Handler, Callable[[], None]]:
    """A collector process: its envs (in-process) and a RolloutCollector over them."""
    torch.set_num_threads(1)
    model.eval()
    local = EnvWorkers(factory, len(envs))
    collector = RolloutCollector(local, model, sm_config, run_seed, seeds_used, envs.start)
    collector.prepare()

    def handle(cmd: str, arg: Any) -> Any:
        if cmd == "collect":
            n_steps, uniforms = arg
            buf, episodes = collector.collect(n_steps, torch.from_numpy(uniforms))
            return buf, episodes, list(collector.seeds_used)
        if cmd == "env_states":
            return collector.env_states()
        if cmd == "load_env_states":
            return collector.load_env_states(arg)
        raise ValueError(f"unknown command {cmd!r}")

    return handle, collector.close


@dataclass(eq=False, repr=False)
class ParallelCollector(CollectorInputs, SlicedCollector):
    """The run's ``n_envs`` envs collected by ``processes`` processes (this one included),
    each stepping its slice of envs and computing their actions (see module doc).

    The arguments: those of :class:`~intent_decision.learning.collector_inputs.
    CollectorInputs`, then ``processes``.
    """

    processes: int | None = None
    """How many (default: one per core, at most one per env); with 1, everything runs in
    this process."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.slices = env_slices(self.n_envs, self.processes or os.cpu_count() or 1)
        seeds = self.seeds_used
        self._workers: list[ForkedWorker] = []
        if len(self.slices) > 1 and "fork" not in mp.get_all_start_methods():
            self.slices = env_slices(self.n_envs, 1)  # no fork (not Linux): one process
        if len(self.slices) > 1:
            for p in self.model.parameters():  # in place: every holder keeps seeing them
                p.share_memory_()
        try:
            for sl in self.slices[1:]:
                setup = functools.partial(
                    _setup,
                    self.factory,
                    self.model,
                    self.state_matrix_config,
                    self.run_seed,
                    seeds[sl.start : sl.stop],
                    sl,
                )
                self._workers.append(
                    ForkedWorker(f"the collector of envs {list(sl)}", setup, start_method="fork")
                )
            self._start_local(self.factory, self.model, self.state_matrix_config, self.run_seed)
            for worker in self._workers:
                worker.receive()  # envs built, graphs traced (or the error raised)
        except BaseException:
            self.close()
            raise

    def _send(self, n_steps: int, uniforms: torch.Tensor) -> None:
        for worker, sl in zip(self._workers, self.slices[1:], strict=True):
            # as numpy: a pickled tensor would travel as a shared-memory handle
            worker.send("collect", (n_steps, uniforms[:, sl.start : sl.stop].numpy().copy()))

    def _receive(self) -> list[tuple[RolloutBuffer, list[EpisodeRecord], list[int]]]:
        return [worker.receive() for worker in self._workers]

    def _remote_env_states(self) -> list[list[EnvState]]:
        for worker in self._workers:
            worker.send("env_states")
        return [worker.receive() for worker in self._workers]

    def _load_remote_env_states(self, states: list[list[EnvState]]) -> None:
        for worker, part in zip(self._workers, states, strict=True):
            worker.send("load_env_states", part)
        for worker in self._workers:
            worker.receive()

    def close(self) -> None:
        """Close every process's envs and end the collector processes."""
        self._close_local()
        for worker in self._workers:
            worker.close()
        self._workers = []


def make_collector(
    factory: EnvFactory,
    n_envs: int,
    model: IntentModel,
    state_matrix_config: StateMatrixConfig,
    run_seed: int,
    seeds_used: list[int] | None = None,
    layout: str = "collectors",
) -> ParallelCollector | RayCollector:
    """The training envs and their collector in the env layout ``layout`` (see
    :data:`~intent_decision.learning.config.ENV_LAYOUTS`); close it with ``close()``.
    Fork before any thread starts (the learner does it before its logger's)."""
    # Ray itself is imported by the RayCollector's methods only
    kind = ParallelCollector if check_env_layout(layout) == "collectors" else RayCollector
    return kind(factory, n_envs, model, state_matrix_config, run_seed, seeds_used)
