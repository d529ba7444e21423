"""Command-line policy specs: :func:`load_policy` turns a spec into a policy.

* ``random``: uniform over the 5 maneuvers (seeded per episode);
* ``idle``: always maneuver 1 (keep lane and speed);
* ``gap``: :class:`~intent_decision.policies.GapAcceptancePolicy`, a rule for the
  intersections;
* ``lookahead`` / ``lookahead_cv`` (``lookahead:horizon=10,svs=cv,candidates=FASTER+IDLE``):
  :class:`~intent_decision.planning.lookahead.LookaheadPolicy`, the privileged ceiling
  that plans on copies of the simulator (evaluation and rendering only);
* ``shield:CKPT[,horizon_s=2.0,margin=0.5,predictions=cv]``: the checkpoint's policy with
  the prediction-based safety check as the decision pipeline's safety layer
  (:class:`~intent_decision.planning.pipeline.IntentAgentPolicy`, row ``ours_shield``);
* ``interactive:CKPT[,hypotheses=false,...]``: the checkpoint's policy proposing, the
  interactive planner (:mod:`~intent_decision.planning.interactive`: maneuver sequences
  against SVs that react, each on its most likely route) deciding;
* a path ending in ``.pt``: a checkpoint of our method (or its ablation), or in ``.npz``:
  its runtime weights (``intent-decision export CKPT --out W.npz``; the same decisions);
* a path ending in ``.zip``: a Stable-Baselines3 baseline (DQN, A2C, PPO).

The factory sits above every kind of policy it builds (planning, learning), so nothing
below the evaluation layer imports it.
"""

from __future__ import annotations

from pathlib import Path

from intent_decision.policies import Policy, reference_policy


class PolicySpecError(ValueError):
    """A policy spec that names nothing loadable."""


def load_policy(spec: str, scenario: str, backend: str | None = None) -> Policy:
    """Build the policy named by ``spec`` for ``scenario``.

    ``backend`` picks the inference backend of a ``.pt`` checkpoint (``numpy`` or
    ``torch``; default: the checkpoint's, ``numpy`` unless it names one); other policies
    ignore it.

    :raises PolicySpecError: for an unknown spec or a missing file.
    :raises intent_decision.models.checkpoint.CheckpointMismatchError: for a checkpoint of
        another scenario or shape.
    """
    try:
        rule = reference_policy(spec, scenario)
    except ValueError as exc:
        raise PolicySpecError(str(exc)) from None
    if rule is not None:
        return rule
    if spec.split(":", 1)[0] in ("lookahead", "lookahead_cv"):
        from intent_decision.planning.lookahead import LookaheadConfig, LookaheadPolicy

        try:
            return LookaheadPolicy(scenario, LookaheadConfig.from_spec(spec))
        except ValueError as exc:
            raise PolicySpecError(str(exc)) from None
    layers = {"shield": "shield", "interactive": "planner"}  # spec prefix -> safety layer
    prefix = spec.split(":", 1)[0]
    if ":" in spec and prefix in layers:
        from intent_decision.planning.pipeline import IntentAgentPolicy
        from intent_decision.planning.shield_config import parse_shield_spec

        parse = parse_shield_spec if prefix == "shield" else parse_interactive_spec
        try:
            ckpt, config = parse(spec) if prefix == "shield" else parse(spec, scenario)
            if not Path(ckpt).is_file():
                raise PolicySpecError(f"policy file not found: {ckpt}")
            layer = {layers[prefix]: config}
            return IntentAgentPolicy.from_checkpoint(ckpt, scenario, backend, **layer)
        except ValueError as exc:  # PolicySpecError too
            raise PolicySpecError(str(exc)) from None
    path = Path(spec)
    if path.suffix in (".pt", ".npz", ".zip") and not path.is_file():
        raise PolicySpecError(f"policy file not found: {spec}")
    if path.suffix in (".pt", ".npz"):
        from intent_decision.planning.pipeline import IntentAgentPolicy

        return IntentAgentPolicy.from_checkpoint(path, scenario, backend)
    if path.suffix == ".zip":
        from intent_decision.learning.baselines import SB3Policy

        return SB3Policy.from_checkpoint(path, scenario)
    raise PolicySpecError(
        f"unknown policy {spec!r}: use 'random', 'idle', 'gap', 'lookahead[_cv]', "
        "a .pt checkpoint (or its .npz runtime weights) or an SB3 .zip"
    )


def parse_interactive_spec(spec: str, scenario: str | None = None):
    """``interactive:CKPT[,key=value...]`` -> (checkpoint path, the planner's
    :class:`~intent_decision.planning.interactive.InteractiveConfig`: the scenario's
    configuration, :meth:`~intent_decision.planning.interactive.InteractiveConfig.for_scenario`,
    or the defaults without a scenario, with the options set); keys: its numeric and
    boolean fields (e.g. ``hypotheses=false``, ``horizon_s=3.0``; ``none`` for an optional
    one, e.g. ``risk_budget=none``).

    :raises ValueError: a missing checkpoint, an unknown key or a bad value (one line).
    """
    import dataclasses

    from intent_decision.planning.interactive import InteractiveConfig

    path, *items = spec.split(":", 1)[1].split(",")
    if not path:
        raise ValueError("policy 'interactive:CKPT' needs a .pt or .npz checkpoint after it")
    kinds = {
        f.name: f.type.replace(" | None", "")
        for f in dataclasses.fields(InteractiveConfig)
        if f.type.replace(" | None", "") in ("float", "int", "bool")
    }
    optional = {f.name for f in dataclasses.fields(InteractiveConfig) if "None" in f.type}
    kwargs: dict[str, object] = {}
    for item in filter(None, items):
        key, sep, value = item.partition("=")
        if not sep or key not in kinds:
            raise ValueError(
                f"interactive option {item!r}: use key=value with key in {', '.join(kinds)}"
            )
        try:
            if key in optional and value.lower() == "none":
                kwargs[key] = None
            elif kinds[key] == "bool":
                if value.lower() not in ("true", "false"):
                    raise ValueError
                kwargs[key] = value.lower() == "true"
            else:
                kwargs[key] = int(value) if kinds[key] == "int" else float(value)
        except ValueError:
            raise ValueError(f"interactive option {key}: bad value {value!r}") from None
    if scenario is None:
        return path, InteractiveConfig(**kwargs)
    return path, InteractiveConfig.for_scenario(scenario, **kwargs)
