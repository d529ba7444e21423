"""What the per-decision latency benches of a planner share: the vehicle tables of real
episodes (:func:`episode_tables`) and the timing of several deciders on them, taking turns
in blocks (:func:`alternating_blocks`).

A bench beside this file imports it as ``from _blocks import ...`` (with its folder first
on ``sys.path``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from intent_decision.scenarios import make_env


def episode_tables(
    scenario: str,
    start: Callable[[Any, int], None],
    decide: Callable[[np.ndarray], int],
    n: int,
) -> list[tuple[bool, np.ndarray]]:
    """At least ``n`` tables ``(episode_start, table)`` of episodes of ``scenario`` (seeds
    900000, 900001, ...) driven by ``decide(table) -> maneuver``; ``start(env, seed)`` at
    each episode's start."""
    env = make_env(scenario)
    out: list[tuple[bool, np.ndarray]] = []
    seed = 900000
    while len(out) < n:
        table, _ = env.reset(seed=seed)
        start(env, seed)
        first = True
        while True:
            out.append((first, table.copy()))
            first = False
            table, _, term, trunc, _ = env.step(decide(table))
            if term or trunc:
                break
        seed += 1
    env.close()
    return out


def alternating_blocks(
    deciders: dict[str, tuple[Callable[[], None], Callable[[np.ndarray], Any]]],
    tables: list[tuple[bool, np.ndarray]],
    decisions: int,
    block: int = 50,
) -> dict[str, np.ndarray]:
    """``decisions`` latencies [ms] of each ``(reset, decide)`` of ``deciders`` on
    ``tables`` (replayed in order, ``reset()`` at every episode start), after 100 warm-up
    decisions each, the deciders taking turns in blocks of ``block``."""
    lat: dict[str, list[float]] = {name: [] for name in deciders}
    pos = dict.fromkeys(deciders, 0)

    def run(name: str, count: int, keep: bool) -> None:
        reset, decide = deciders[name]
        for _ in range(count):
            start, table = tables[pos[name] % len(tables)]
            pos[name] += 1
            if start:
                reset()
            t0 = time.perf_counter()
            decide(table)
            if keep:
                lat[name].append((time.perf_counter() - t0) * 1e3)

    for name in deciders:
        run(name, 100, keep=False)
    while min(len(v) for v in lat.values()) < decisions:
        for name in deciders:
            run(name, block, keep=True)
    return {name: np.asarray(v[:decisions]) for name, v in lat.items()}
