"""What a multi-process collector of a run's envs is built from (:class:`CollectorInputs`):
the fields, and so the first arguments, of
:class:`~intent_decision.learning.collectors.ParallelCollector` (the ``collectors`` env
layout) and :class:`~intent_decision.learning.ray_collectors.RayCollector` (``ray``).
"""

from __future__ import annotations

from dataclasses import dataclass

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.learning.workers import EnvFactory
from intent_decision.models.networks import IntentModel


@dataclass(eq=False, repr=False)
class CollectorInputs:
    """The arguments a collector of a run's envs shares with the other layout's; a
    subclass (a dataclass too) adds its own after them and finishes its construction in
    ``__post_init__``, after this one's."""

    factory: EnvFactory
    """Builds one env (picklable)."""
    n_envs: int
    """The run's envs, all slices together."""
    model: IntentModel
    """The learner's model: every slice acts with its current weights."""
    state_matrix_config: StateMatrixConfig
    run_seed: int
    seeds_used: list[int] | None = None
    """Per env of the run, training seeds consumed so far (for ``--resume``); given:
    those of a saved run (missing envs: 0), else zeros."""

    def __post_init__(self) -> None:
        self.n_envs = int(self.n_envs)
        self.seeds_used = (list(self.seeds_used or []) + [0] * self.n_envs)[: self.n_envs]
