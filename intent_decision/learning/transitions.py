"""The joint update from recorded transitions: the ROS trainer node's learner.

The trainer node (:mod:`intent_decision.ros.trainer_node`) records transitions, from the
live topics or from bags (vehicle states, the maneuvers sent, the episode events with
their rewards), and hands a batch of them to :func:`update_from_transitions`:
:func:`buffer_from_transitions` turns them into a one-env
:class:`~intent_decision.learning.rollout.RolloutBuffer` (histories, intentions, the plan
features of a ``plan_features`` model through
:func:`~intent_decision.planning.shield.plan_checker`, the held maneuvers' decision
steps, log-probabilities and values of the current model), and one
:class:`~intent_decision.learning.ppo_update.JointUpdate` (Algorithm 1 lines 15-25) runs
on it, as in :class:`~intent_decision.learning.joint_ppo.JointPPO`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.learning.config import JointPPOConfig
from intent_decision.learning.learner_checkpoint import save_learner_checkpoint
from intent_decision.learning.ppo_update import JointUpdate, make_optimizers
from intent_decision.learning.rollout import RolloutBuffer
from intent_decision.methods import LEARNERS
from intent_decision.models.agent import ManeuverHold
from intent_decision.models.networks import N_PLAN, IntentModel, with_plan
from intent_decision.models.traced import TracedGraphs, latest_sample
from intent_decision.planning.shield import plan_checker


def buffer_from_transitions(
    model: IntentModel,
    state_matrix_config: StateMatrixConfig,
    batch: list[dict[str, Any]],
    scenario: str | None = None,
) -> RolloutBuffer:
    """A one-env :class:`RolloutBuffer` from recorded transitions (ROS trainer node / bags).

    Each transition is ``{"episode", "step", "table", "action", "reward", "terminated",
    "truncated"}``; they are ordered by (episode, step). Histories and intentions are
    rebuilt with a fresh trajectory buffer per episode, log-probabilities and values are
    the *current* model's (the recorded actions came from this policy, so the PPO ratio
    starts at 1). With a ``decision_period`` > 1 the decisions are the steps at which
    the nodes' :class:`~intent_decision.models.agent.ManeuverHold` decided. A change of
    episode id without a done flag counts as a truncation.
    Recordings carry no final observation: the last table of an episode stands in for
    it (targets/bootstrap of that step use it). A ``plan_features`` model's checks are
    recomputed on the current predictor's decoded futures, tracking the recorded
    maneuvers (as the nodes computed them); they need the ``scenario``.
    """
    items = sorted(batch, key=lambda d: (d["episode"], d["step"]))
    cfg = model.config
    if cfg.plan_features and scenario is None:
        raise ValueError("a plan_features model's transitions need the scenario")
    buf = RolloutBuffer.allocate(
        len(items), 1, cfg.n_svs, cfg.horizon, cfg.intention_dim, cfg.plan_features
    )
    _record(buf, items, model, state_matrix_config)
    _evaluate(buf, items, model, scenario)
    return buf


def _record(
    buf: RolloutBuffer,
    items: list[dict[str, Any]],
    model: IntentModel,
    state_matrix_config: StateMatrixConfig,
) -> None:
    """What the transitions themselves give (tables, histories, states, decisions, actions,
    rewards, episode ends), into ``buf``'s env 0."""
    cfg = model.config
    T = len(items)
    traj = TrajectoryBuffer(cfg.horizon)
    hold = ManeuverHold(cfg.decision_period)  # the steps the nodes decided at
    n_rows = 1 + cfg.n_svs
    for t, item in enumerate(items):
        if t == 0 or item["episode"] != items[t - 1]["episode"]:
            traj.reset()
        buf.decision[t, 0] = hold.due(item["episode"], item["step"])
        hold.hold(item["episode"], item["step"], int(item["action"]))
        table = np.zeros((n_rows, 8), np.float32)
        src = np.asarray(item["table"], np.float32)[:n_rows]
        table[: len(src)] = src
        traj.push(table)
        h, m = traj.sv_histories(table)
        buf.tables[t, 0], buf.hist[t, 0], buf.hist_mask[t, 0] = table, h, m
        buf.states[t, 0] = state_matrix(table, state_matrix_config)
        buf.ids[t, 0] = table[1:, 1].astype(np.int64)
        buf.sv_present[t, 0] = table[1:, 0] > 0.5
        buf.actions[t, 0] = int(item["action"])
        buf.rewards[t, 0] = float(item["reward"])
        last_of_episode = t == T - 1 or items[t + 1]["episode"] != item["episode"]
        buf.terminated[t, 0] = bool(item["terminated"])
        buf.truncated[t, 0] = not item["terminated"] and (
            bool(item["truncated"]) or (last_of_episode and t < T - 1)
        )
    for t in range(T):
        same = t + 1 < T and items[t + 1]["episode"] == items[t]["episode"]
        buf.next_tables[t, 0] = buf.tables[t + 1, 0] if same else buf.tables[t, 0]


def _evaluate(
    buf: RolloutBuffer, items: list[dict[str, Any]], model: IntentModel, scenario: str | None
) -> None:
    """What the current model gives on the recorded steps of ``buf`` (intentions, plan
    features, log-probabilities of the recorded actions, values, bootstraps)."""
    cfg = model.config
    T = len(items)
    with torch.no_grad():
        S = torch.from_numpy(buf.states[:, 0])
        if cfg.use_intentions:
            p, _ = model.predictor.from_history(
                torch.from_numpy(buf.hist[:, 0].reshape(-1, cfg.horizon, 6)),
                torch.from_numpy(buf.hist_mask[:, 0].reshape(-1, cfg.horizon)),
            )
            p = p.reshape(T, cfg.n_svs, cfg.intention_dim).numpy()
        else:
            p = np.zeros((T, cfg.n_svs, cfg.intention_dim), np.float32)
        if cfg.plan_features:
            p = with_plan(p, _recorded_plans(model, buf, items, str(scenario)))
        buf.intentions[:, 0] = p
        P = torch.from_numpy(buf.intentions[:, 0])
        logits = model.logits(S, P)
        buf.logprobs[:, 0] = (
            torch.log_softmax(logits, -1).gather(1, torch.from_numpy(buf.actions[:, :1])).squeeze(1)
        ).numpy()
        values = model.value(S, P).numpy()
    buf.values[:, 0] = values
    buf.final_values[:, 0] = np.where(buf.truncated[:, 0], values, 0.0)
    done_last = buf.terminated[-1, 0] or buf.truncated[-1, 0]
    buf.last_values[0] = 0.0 if done_last else values[-1]


def _recorded_plans(
    model: IntentModel, buf: RolloutBuffer, items: list[dict[str, Any]], scenario: str
) -> np.ndarray:
    """The plan features ``(T, N_PLAN)`` of a one-env buffer of recorded transitions: per
    episode, the candidates' check on the decoded futures (constant velocity alone without
    the predictor), tracking the recorded maneuvers."""
    cfg = model.config
    graphs = TracedGraphs(model, cfg.n_svs)
    check = plan_checker(scenario, cfg)
    plans = np.zeros((len(items), N_PLAN), np.float32)
    for t, item in enumerate(items):
        if t == 0 or item["episode"] != items[t - 1]["episode"]:
            check.reset()
        else:
            check.follow(int(items[t - 1]["action"]))
        xy = None
        if cfg.use_intentions:
            h, m = torch.from_numpy(buf.hist[t, 0]), torch.from_numpy(buf.hist_mask[t, 0])
            p, ref = graphs.predictor(h, m)
            xy = graphs.decode_xy(p, ref, latest_sample(model.decoder, h, m)).numpy()
        plans[t] = check.clearances(buf.tables[t, 0], xy)
    return plans


def update_from_transitions(
    ckpt: Any, batch: list[dict[str, Any]], output_dir: str | Path, update_index: int = 0
) -> Path:
    """One joint update (Algorithm 1 lines 15-25) from recorded transitions; writes
    ``<output_dir>/update_<index>.pt`` and returns its path.

    Entry point of the ROS trainer node. ``ckpt`` is a loaded
    :class:`~intent_decision.models.checkpoint.Checkpoint`; its ``model`` is updated in
    place (so consecutive calls continue training). Hyper-parameters come from the
    checkpoint's ``training["config"]`` when present (the nested form or the flat one of
    earlier versions: :meth:`JointPPOConfig.from_dict`), else the defaults. Optimizer
    state is not carried across calls (fresh Adam per update).
    """
    saved = dict(ckpt.training.get("config", {}) or {})
    if ckpt.method in LEARNERS:
        saved["method"] = ckpt.method
    saved["scenario"] = ckpt.scenario
    config = JointPPOConfig.from_dict(saved)
    update = JointUpdate(ckpt.model, config, make_optimizers(ckpt.model, config))
    global_step = int(ckpt.training.get("global_step", 0)) + len(batch)
    n_updates = int(ckpt.training.get("n_updates", 0)) + 1
    buf = buffer_from_transitions(ckpt.model, ckpt.state_matrix, batch, ckpt.scenario)
    buf.finalize(config.gamma, config.gae_lambda)
    ckpt.model.train()
    update(buf)
    ckpt.model.eval()
    ckpt.training.update(global_step=global_step, n_updates=n_updates)
    return save_learner_checkpoint(
        Path(output_dir) / f"update_{int(update_index)}.pt",
        ckpt.model,
        config,
        ckpt.state_matrix,
        global_step=global_step,
        n_updates=n_updates,
        episodes=int(ckpt.training.get("episodes", 0)),
        seeds_used=list(ckpt.training.get("seeds_used", [])),
    )
