"""Planning around the learned policy: the lookahead reference and the prediction shield.

* :mod:`~intent_decision.planning.lookahead`: the privileged simulator-copy lookahead,
  the ceiling the learned rows are read against (evaluation only);
* :mod:`~intent_decision.planning.shield`: the prediction-based safety check of
  ``ours_shield``, a light kinematic rollout of the ego against the SVs' decoded futures,
  the same in ``evaluate`` and ``planner_node`` (no simulator involved).
"""
