"""ROS 2 shells over the core: topic contracts, the five nodes, bags and the bring-up.

:mod:`intent_decision.ros.contracts` (with :mod:`~intent_decision.ros.cdr`, its
serialized fast path, and :mod:`~intent_decision.ros.markers`) is the only code that knows
message layouts.
What the nodes share, one purpose a module:

* :mod:`~intent_decision.ros.parameters`: ``declare`` (one-line errors), the shipped
  ``config/<node>.yaml`` defaults, the shared parameter sets (agent, shield, autostart);
* :mod:`~intent_decision.ros.help`: ``--help`` from a node class's declarations, no ROS;
* :mod:`~intent_decision.ros.runner`: ``run_node``, the main of every node program;
* :mod:`~intent_decision.ros.lifecycle`: autostart, the shutdown transition, release;
* :mod:`~intent_decision.ros.diagnostics`: drop counters on /diagnostics, sequence gaps;
* :mod:`~intent_decision.ros.intake`: messages decoded, or dropped and counted;
* :mod:`~intent_decision.ros.checkpoints`: resolve, checksum and reload the weights;
* :mod:`~intent_decision.ros.agent_node`: the base classes of predictor, planner and
  decision_node.
"""
