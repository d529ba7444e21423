"""Seed ranges that keep evaluation and training episodes disjoint *by construction*.

Every episode in this project is reset with an explicit integer seed.

* Evaluation episodes use seeds in ``[0, TRAIN_SEED_BASE)``: ``evaluate --seed 10000
  --episodes 100`` runs the episodes seeded 10000..10099.
* Training episodes use seeds in ``[TRAIN_SEED_BASE, 2**31)``, drawn from a generator
  seeded by the run's ``--seed``; :func:`training_episode_seeds` is the only source.

:func:`check_eval_seeds` refuses an evaluation range that reaches into the training range.
"""

from __future__ import annotations

import numpy as np

TRAIN_SEED_BASE = 1_000_000
"""First seed of the training range; evaluation seeds are below it."""
SEED_MAX = 2**31 - 1


def check_eval_seeds(first_seed: int, episodes: int) -> list[int]:
    """The evaluation seeds ``first_seed .. first_seed + episodes - 1``.

    :raises ValueError: if any of them is negative or in the training range.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if first_seed < 0 or first_seed + episodes > TRAIN_SEED_BASE:
        raise ValueError(
            f"evaluation seeds must lie in [0, {TRAIN_SEED_BASE}) (training uses the rest), "
            f"got {first_seed}..{first_seed + episodes - 1}"
        )
    return list(range(first_seed, first_seed + episodes))


TABLE2_SEEDS = range(10000, 10100)
"""Table II's evaluation episodes (``reproduce``'s defaults); nothing is tuned on them."""


def check_validation_seeds(first_seed: int, episodes: int) -> list[int]:
    """The seeds of a validation (tuning, diagnosis) run, as :func:`check_eval_seeds`.

    :raises ValueError: also if any of them is one of :data:`TABLE2_SEEDS`.
    """
    seeds = check_eval_seeds(first_seed, episodes)
    if first_seed < TABLE2_SEEDS.stop and first_seed + episodes > TABLE2_SEEDS.start:
        raise ValueError(
            f"validation seeds must avoid Table II's {TABLE2_SEEDS.start}..{TABLE2_SEEDS.stop - 1} "
            f"(e.g. start at 900000), got {first_seed}..{first_seed + episodes - 1}"
        )
    return seeds


class TrainingSeeds:
    """Endless stream of training episode seeds for one run and one environment index.

    :param run_seed: the run's ``--seed``.
    :param env_index: index of the environment in a vector env.
    """

    def __init__(self, run_seed: int, env_index: int = 0) -> None:
        self._rng = np.random.default_rng([int(run_seed), int(env_index), 0x1D])

    def next(self) -> int:
        """The seed of the next training episode (always >= ``TRAIN_SEED_BASE``)."""
        return int(self._rng.integers(TRAIN_SEED_BASE, SEED_MAX))


def training_episode_seeds(run_seed: int, env_index: int, count: int) -> list[int]:
    """The first ``count`` training episode seeds of a run's environment ``env_index``."""
    stream = TrainingSeeds(run_seed, env_index)
    return [stream.next() for _ in range(count)]
