"""intent_decision: integrated intention prediction and decision-making for autonomous driving.

The core (``scenarios``, ``features``, ``models``, ``learning``, ``evaluation``) is ROS-free;
``intent_decision.ros`` holds thin ROS 2 node shells over it.

``import intent_decision`` registers the four scenarios as Gymnasium ids
``intent_decision/<scenario>-v0`` (see :data:`ENV_STEPS`), so after it
``gymnasium.make("intent_decision/straight_road-v0")`` works. In a fresh interpreter,
without the import, ``gymnasium.make("intent_decision:intent_decision/straight_road-v0")``
imports the package first (Gymnasium 1.x's ``module:id`` form; Gymnasium 1.0 dropped the
``gymnasium.envs`` entry-point plugins). The registration stores entry-point strings only:
gymnasium (and numpy) are imported here, highway-env and torch on the first ``make``.
"""

__version__ = "0.3.0"
"""The one version string: ``setup.py`` reads it, ``package.xml`` repeats it (tested)."""

#: The registered scenarios and their ``max_episode_steps`` (``duration`` x
#: ``policy_frequency`` of each :class:`~intent_decision.scenarios.ScenarioConfig`). Written
#: out here because importing the scenario configs imports highway-env;
#: ``test/test_release.py`` checks the numbers against the configs. With a ``duration``
#: override (``gymnasium.make(id, duration=...)``) pass ``max_episode_steps`` too.
ENV_STEPS: dict[str, int] = {
    "straight_road": 300,
    "intersection_v0": 100,
    "intersection_v1": 100,
    "roundabout": 125,
    "on_ramp": 300,
}


def register_envs() -> list[str]:
    """Register ``intent_decision/<scenario>-v0`` for every scenario; returns the ids.

    Idempotent (an id already in the registry is left alone). Entry point
    ``intent_decision.scenarios:make_env`` with ``kwargs={"name": <scenario>}``, the
    time limit of :data:`ENV_STEPS`, Gymnasium's env checker off (the scenarios are
    tested). Returns ``[]`` where gymnasium is not installed (a ROS-only install).
    """
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is in requirements.txt
        return []
    ids = []
    for name, steps in ENV_STEPS.items():
        env_id = f"intent_decision/{name}-v0"
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="intent_decision.scenarios:make_env",
                kwargs={"name": name},
                max_episode_steps=steps,
                disable_env_checker=True,
            )
        ids.append(env_id)
    return ids


register_envs()
