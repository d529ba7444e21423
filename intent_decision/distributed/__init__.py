"""Training runs at scale: the Table II plan and sweeps, each run a Ray task.

* :mod:`~intent_decision.distributed.runs`: one training run (:class:`RunSpec`), its state
  on disk (finished / resumable / new) and :func:`train_run`, which trains it through the
  Python API (``JointPPO`` or ``train_baseline``), resuming an interrupted run from its
  last checkpoint. No Ray here.
* :mod:`~intent_decision.distributed.executor`: :func:`execute_runs` runs a list of specs
  as Ray tasks (a local Ray by default, ``address`` to join a cluster), skips finished
  runs, retries a failed run a bounded number of times, shows runs done / running /
  failed and env steps, and returns a :class:`RunReport` per run.
* :mod:`~intent_decision.distributed.sweep`: ``intent-decision sweep``, a grid over config
  fields, reward weights, scenarios, methods and seeds, each point trained and evaluated.

Ray is imported inside the executor's functions only: importing this package, the core,
``evaluate`` and the ROS nodes never imports it.
"""

from __future__ import annotations

from intent_decision.distributed.runs import RunSpec, run_state, train_run

__all__ = ["RunSpec", "run_state", "train_run"]
