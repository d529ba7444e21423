"""Driving a policy through a scenario's episode, shared by the test modules (imported as
``episodes``: pytest puts this directory on ``sys.path``)."""

from __future__ import annotations

from intent_decision.policies import start_episode
from intent_decision.scenarios import make_env


def drive(policy, scenario: str, seed: int, steps: int = 60) -> list[int]:
    """The maneuvers ``policy`` sends in the first ``steps`` steps of episode ``seed``."""
    env = make_env(scenario)
    table, _ = env.reset(seed=seed)
    start_episode(policy, env, seed)
    actions: list[int] = []
    for _ in range(steps):
        actions.append(int(policy.act(table)))
        table, _, terminated, truncated, _ = env.step(actions[-1])
        if terminated or truncated:
            break
    env.close()
    return actions
