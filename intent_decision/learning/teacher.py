"""Teacher warm start of ``ours_teacher``: DAgger from the lookahead, then joint PPO.

The privileged lookahead (:mod:`intent_decision.planning.lookahead`, perfect foresight)
labels the states the student visits; the student is our model (spectrum attention net
plus ego-attention actor and critic), and what it learns here is what joint PPO
(Algorithm 1) then starts from (``JointPPOConfig.init_checkpoint``).

Per round ``r`` (``rounds`` of them), ``episodes_per_round`` training episodes (seeds of
:class:`~intent_decision.seeding.TrainingSeeds` stream ``TEACHER_STREAM + r``, never an
evaluation or validation seed) are driven by the teacher with probability ``beta_r =
beta_decay ** r`` per decision and by the student's arg-max otherwise (round 0: the
teacher alone); every decision (``decision_period``, as in training) is labelled with
the teacher's maneuver. After each round the aggregated data trains, from where the
previous round left off:

* the predictor by ``L_pred`` on every step's SV histories and true futures (the same
  loss and code as joint PPO's predictor step);
* the actor by cross-entropy on the labels, each maneuver weighted by ``(1 / its
  frequency) ** class_weight_power`` (the decisive maneuvers, SLOWER above all, are
  rare), on ``S_t`` and the current predictor's (detached) intentions (a
  ``plan_features`` model, the ``ours_plan`` student, also on the candidates' check
  against the decoded futures, as computed when the decision was collected:
  :func:`~intent_decision.planning.shield.plan_checker`);
* the critic by regression on the discounted returns that followed each decision (so
  PPO's first advantages are not those of a random critic).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from intent_decision.features.state_matrix import state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.features.vehicle_table import ID, PRESENCE
from intent_decision.learning.config import JointPPOConfig
from intent_decision.learning.ppo_update import Optimizers, make_optimizers
from intent_decision.learning.predictor_worker import (
    PredictorJob,
    run_predictor_steps,
    warm_loss_graph,
)
from intent_decision.learning.targets import prediction_targets
from intent_decision.models.agent import ManeuverHold
from intent_decision.models.checkpoint import save_checkpoint
from intent_decision.models.config import check_at_least_one
from intent_decision.models.networks import IntentModel, with_plan
from intent_decision.models.traced import TracedGraphs, latest_sample
from intent_decision.planning.shield import plan_checker
from intent_decision.seeding import TrainingSeeds

TEACHER_NAME = "teacher.pt"
"""The student in the run dir of a method with a teacher (``warm_started``; its rounds'
state beside it as ``teacher.pt.rounds.pt``)."""

TEACHER_STREAM = 1000
"""Training-seed stream index of round 0's episodes (round r: ``TEACHER_STREAM + r``);
joint PPO's envs use streams 0..n_envs-1."""


@dataclass(frozen=True)
class TeacherConfig:
    """DAgger settings of the warm start (see the module docstring)."""

    teacher: str = "lookahead"
    """Spec of the teacher: a lookahead (``lookahead[_cv][:options]``, see
    :class:`~intent_decision.planning.lookahead.LookaheadConfig`; it reads the simulator)
    or a reference rule (``idle``, ``random``, ``gap``)."""
    rounds: int = 4
    """DAgger rounds (round 0 driven by the teacher alone)."""
    episodes_per_round: int = 40
    """Training episodes collected per round."""
    beta_decay: float = 0.5
    """Round r lets the teacher drive a decision with probability ``beta_decay ** r``."""
    epochs: int = 30
    """Actor and critic epochs over the aggregated decisions after each round."""
    pred_epochs: int = 2
    """Predictor epochs over the aggregated steps after each round."""
    batch_size: int = 256
    """Decisions per actor / critic minibatch."""
    learning_rate: float = 1e-3
    """Adam step size of actor and critic."""
    class_weight_power: float = 0.5
    """Label weights ``(1 / frequency) ** power`` (0: unweighted, 1: balanced)."""

    def __post_init__(self) -> None:
        check_at_least_one(
            self, ("rounds", "episodes_per_round", "epochs", "batch_size"), "teacher "
        )
        if not 0.0 <= self.beta_decay <= 1.0:
            raise ValueError(f"teacher beta_decay must be in [0, 1], got {self.beta_decay}")


@dataclass
class Dataset:
    """Aggregated DAgger data: every step's SV histories and futures (predictor), every
    decision's state, histories, label and return (actor, critic)."""

    hist: list[np.ndarray] = dataclasses.field(default_factory=list)  # (T, N, H, 6) each
    hist_mask: list[np.ndarray] = dataclasses.field(default_factory=list)
    future: list[np.ndarray] = dataclasses.field(default_factory=list)
    future_mask: list[np.ndarray] = dataclasses.field(default_factory=list)
    present: list[np.ndarray] = dataclasses.field(default_factory=list)
    decision: list[np.ndarray] = dataclasses.field(default_factory=list)  # (T,) bool
    states: list[np.ndarray] = dataclasses.field(default_factory=list)  # (T, 1+N, 7)
    labels: list[np.ndarray] = dataclasses.field(default_factory=list)  # (T,) int64
    returns: list[np.ndarray] = dataclasses.field(default_factory=list)  # (T,) float32
    plan: list[np.ndarray] = dataclasses.field(default_factory=list)  # (T, N_PLAN) float32
    """The candidates' check at each step (``plan_features`` models; empty otherwise)."""

    def cat(self, name: str) -> np.ndarray:
        return np.concatenate(getattr(self, name), axis=0)

    @property
    def n_decisions(self) -> int:
        return int(sum(d.sum() for d in self.decision))


def _student_action(graphs: TracedGraphs, state: np.ndarray, p: np.ndarray) -> int:
    logits, _ = graphs.actor_critic(torch.from_numpy(state)[None], torch.from_numpy(p)[None])
    return int(torch.argmax(logits[0]))


def _intentions(
    graphs: TracedGraphs, hist: np.ndarray, mask: np.ndarray, table: np.ndarray, check: Any
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(policy input P, plan features or None)`` of one step: the SVs' intentions, and
    for a ``plan_features`` model (``check``: its plan checker) the candidates' check
    against the decoded futures in the ego's row in front (:func:`with_plan`)."""
    h, m = torch.from_numpy(hist), torch.from_numpy(mask)
    p, ref = graphs.predictor(h, m)
    if check is None:
        return p.numpy(), None
    xy = graphs.decode_xy(p, ref, latest_sample(graphs.model.decoder, h, m)).numpy()
    plan = check.clearances(table, xy)
    return with_plan(p.numpy(), plan), plan


def collect_episode(
    env: Any,
    teacher: Any,
    graphs: TracedGraphs,
    config: JointPPOConfig,
    sm_config: Any,
    seed: int,
    beta: float,
    rng: np.random.Generator,
) -> dict[str, Any]:
    """One episode reset with ``seed``: the teacher labels every decision, and drives it
    with probability ``beta`` (drawn from ``rng``; else the student's arg-max). Returns
    its arrays."""
    from intent_decision.policies import start_episode

    model_cfg = graphs.model.config
    horizon = model_cfg.horizon
    table, _ = env.reset(seed=int(seed))
    start_episode(teacher, env, seed)
    buffer = TrajectoryBuffer(horizon)
    hold = ManeuverHold(model_cfg.decision_period)
    check = plan_checker(config.scenario, model_cfg) if model_cfg.plan_features else None
    rows: dict[str, list] = {
        k: [] for k in ("table", "hist", "mask", "state", "label", "dec", "plan")
    }
    rewards, nexts = [], []
    outcome, t = None, 0
    while True:
        table = np.asarray(table, np.float32)
        buffer.push(table)
        hist, mask = buffer.sv_histories(table)
        state = state_matrix(table, sm_config)
        due = hold.due(0, t)
        label, plan = -1, None
        if due or check is not None:  # (a check tracks the ego at every step)
            with torch.inference_mode():
                p, plan = _intentions(graphs, hist, mask, table, check)
        if due:
            label = int(teacher.act(table))
            with torch.inference_mode():
                student = _student_action(graphs, state, p)
            proposal = label if rng.random() < beta else student
        action = hold.hold(0, t, proposal if due else 0)
        if check is not None:
            check.follow(int(action))
        for key, value in zip(rows, (table, hist, mask, state, label, due, plan), strict=True):
            rows[key].append(value)
        table, reward, terminated, truncated, info = env.step(int(action))
        rewards.append(float(reward))
        nexts.append(np.asarray(table, np.float32))
        t += 1
        if terminated or truncated:
            outcome = info.get("outcome") or ("timeout" if truncated else "collision")
            break
    assert len(rows["label"]) == t
    return _episode_arrays(rows, rewards, nexts, horizon, config.gamma, check is not None, outcome)


def _episode_arrays(
    rows: dict[str, list],
    rewards: list[float],
    nexts: list[np.ndarray],
    horizon: int,
    gamma: float,
    has_plan: bool,
    outcome: str | None,
) -> dict[str, Any]:
    """What :func:`collect_episode` returns, from the per-step ``rows`` it recorded, the
    rewards and the tables each step returned: adds the prediction targets and the
    discounted returns."""
    t = len(rewards)
    tables = np.stack(rows["table"])
    ids = tables[:, 1:, ID].astype(np.int64)[:, None]
    present = (tables[:, 1:, PRESENCE] > 0.5)[:, None]
    dones = np.zeros((t, 1), bool)
    dones[-1] = True
    future, future_mask = prediction_targets(np.stack(nexts)[:, None], ids, present, dones, horizon)
    # discounted return from each step to the episode's end (no bootstrap at a timeout:
    # the warm start has no critic yet)
    returns = np.zeros(t, np.float32)
    acc = 0.0
    for k in reversed(range(t)):
        acc = rewards[k] + gamma * acc
        returns[k] = acc
    return {
        "hist": np.stack(rows["hist"]),
        "hist_mask": np.stack(rows["mask"]),
        "future": future[:, 0],
        "future_mask": future_mask[:, 0],
        "present": present[:, 0],
        "decision": np.asarray(rows["dec"], bool),
        "states": np.stack(rows["state"]),
        "labels": np.asarray(rows["label"], np.int64),
        "returns": returns,
        "plan": np.stack(rows["plan"]) if has_plan else np.zeros((t, 0), np.float32),
        "outcome": outcome,
    }


_WORKER: tuple | None = None
"""``(env, teacher, graphs, config, state-matrix config)`` of the round being collected
(forked workers inherit it, the student's current weights included)."""


def _episode(job: tuple) -> dict[str, Any]:
    seed, beta, key = job
    env, teacher, graphs, config, sm = _WORKER
    return collect_episode(env, teacher, graphs, config, sm, seed, beta, np.random.default_rng(key))


def _episodes(jobs: list[tuple], workers: int):
    """The episodes of ``jobs`` in order, collected here or by ``workers`` forked
    processes (each episode draws from its own random stream: the same data either way)."""
    import multiprocessing as mp

    if workers <= 1 or "fork" not in mp.get_all_start_methods():
        yield from map(_episode, jobs)
        return
    with mp.get_context("fork").Pool(workers, torch.set_num_threads, (1,)) as pool:
        yield from pool.imap(_episode, jobs)


def class_weights(labels: np.ndarray, power: float, n_actions: int = 5) -> np.ndarray:
    """Per-maneuver loss weights ``(1 / frequency) ** power``, mean 1 over the labels."""
    counts = np.bincount(labels, minlength=n_actions).astype(np.float64)
    freq = counts / max(1, counts.sum())
    w = np.where(counts > 0, (1.0 / np.maximum(freq, 1e-12)) ** power, 0.0)
    return (w / max(1e-12, (w[labels]).mean())).astype(np.float32)


def fit_policy(
    model: IntentModel,
    data: Dataset,
    teach: TeacherConfig,
    optimizers: tuple[torch.optim.Optimizer, torch.optim.Optimizer],
    generator: torch.Generator,
) -> dict[str, float]:
    """Actor by weighted cross-entropy on the labels, critic by MSE on the returns, on
    the aggregated decisions with the current predictor's detached intentions."""
    cfg = model.config
    dec = data.cat("decision")
    S = torch.from_numpy(data.cat("states")[dec])
    hist = torch.from_numpy(data.cat("hist")[dec])
    mask = torch.from_numpy(data.cat("hist_mask")[dec])
    labels = data.cat("labels")[dec]
    y = torch.from_numpy(labels)
    ret = torch.from_numpy(data.cat("returns")[dec])
    with torch.no_grad():
        if cfg.use_intentions:
            p, _ = model.predictor.from_history(
                hist.reshape(-1, cfg.horizon, 6), mask.reshape(-1, cfg.horizon)
            )
            P = p.reshape(len(S), cfg.n_svs, cfg.intention_dim)
        else:
            P = torch.zeros(len(S), cfg.n_svs, cfg.intention_dim)
        if cfg.plan_features:
            P = torch.from_numpy(with_plan(P.numpy(), data.cat("plan")[dec]))
    weight = torch.from_numpy(class_weights(labels, teach.class_weight_power))
    ce = nn.CrossEntropyLoss(weight=weight)
    actor_opt, critic_opt = optimizers
    params = [*model.actor.parameters(), *model.critic.parameters()]
    losses = []
    for _ in range(teach.epochs):
        perm = torch.randperm(len(S), generator=generator)
        for start in range(0, len(S), teach.batch_size):
            idx = perm[start : start + teach.batch_size]
            logits, values = model.logits_and_value(S[idx], P[idx])
            loss_pi = ce(logits, y[idx])
            loss_v = ((values - ret[idx]) ** 2).mean()
            for p_ in params:
                p_.grad = None
            (loss_pi + 0.5 * loss_v).backward()
            nn.utils.clip_grad_norm_(params, 0.5)
            actor_opt.step()
            critic_opt.step()
            losses.append((float(loss_pi.detach()), float(loss_v.detach())))
    with torch.no_grad():
        logits, _ = model.logits_and_value(S, P)
        acc = (logits.argmax(-1) == y).float()
    per_class = {
        f"teacher/accuracy_{k}": float(acc[y == k].mean()) for k in range(5) if (y == k).any()
    }
    tail = np.asarray(losses[-10:])
    return {
        "teacher/loss_policy": float(tail[:, 0].mean()),
        "teacher/loss_value": float(tail[:, 1].mean()),
        "teacher/accuracy": float(acc.mean()),
        **per_class,
    }


def _same_config(saved: dict[str, Any], config: JointPPOConfig) -> bool:
    """Whether a saved ``config.to_dict()`` (nested, or the flat form of earlier
    versions) is ``config``."""
    try:
        return JointPPOConfig.from_dict(saved) == config
    except ValueError:
        return False


def warm_start(
    config: JointPPOConfig,
    teach: TeacherConfig,
    out: str | Path,
    progress: bool = True,
    env_overrides: dict[str, Any] | None = None,
    workers: int = 1,
) -> Path:
    """Run the DAgger warm start for ``config`` (its scenario, model, decision period and
    seed) and save the student as a checkpoint at ``out`` (what ``init_checkpoint``
    names); returns its path. The per-round statistics go into the checkpoint's
    ``training["teacher"]``. Resumable: the state after each finished round is kept
    beside ``out`` (``<out>.rounds.pt``), and a rerun with the same settings goes on after
    the last round it holds."""
    from intent_decision.learning.joint_ppo import _scenario_info, seed_everything
    from intent_decision.planning.lookahead import LookaheadConfig, LookaheadPolicy
    from intent_decision.policies import reference_policy
    from intent_decision.scenarios import make_env

    global _WORKER
    seed_everything(config.seed)
    n_svs, dt, sm = _scenario_info(config.scenario)
    model = IntentModel(config.model_config(n_svs, dt))
    optimizers = make_optimizers(model, config)
    for opt in (optimizers.actor, optimizers.critic):
        opt.param_groups[0]["lr"] = teach.learning_rate
    graphs = TracedGraphs(model, n_svs, 1)
    env = make_env(config.scenario, None, **config.reward, **(env_overrides or {}))
    teacher = reference_policy(teach.teacher, config.scenario) or LookaheadPolicy(
        config.scenario, LookaheadConfig.from_spec(teach.teacher)
    )
    generator = torch.Generator().manual_seed(config.seed)
    pred_graph = warm_loss_graph(model, config.pred_max_svs) if config.use_intentions else None
    state_path = Path(str(out) + ".rounds.pt")
    state_path.parent.mkdir(parents=True, exist_ok=True)
    data, history = _load_rounds(state_path, teach, config, model, optimizers, generator)
    first_round = len(history)
    bar = tqdm(
        total=teach.rounds * teach.episodes_per_round,
        initial=first_round * teach.episodes_per_round,
        desc="teacher",
        unit="ep",
        disable=not progress,
    )
    try:
        _WORKER = (env, teacher, graphs, config, sm)  # what forked workers inherit
        for r in range(first_round, teach.rounds):
            student = (model, optimizers, pred_graph, generator)
            stats = _dagger_round(r, teach, config, workers, student, data, bar)
            history.append(stats)
            _save_rounds(state_path, teach, config, model, optimizers, data, history, generator)
            bar.write(
                f"round {r}: beta {stats['beta']:.2f}, success {stats['success_rate']:.2f}, "
                f"{stats['decisions']} decisions {stats['label_counts']}, "
                f"accuracy {stats['teacher/accuracy']:.3f}"
            )
    finally:
        bar.close()
        env.close()
    model.eval()
    return save_checkpoint(
        out,
        model,
        scenario=config.scenario,
        method=config.method,
        state_matrix=sm,
        training={
            "config": config.to_dict(),
            "teacher": {"config": dataclasses.asdict(teach), "rounds": history},
            "seed": config.seed,
        },
    )


def _dagger_round(
    r: int,
    teach: TeacherConfig,
    config: JointPPOConfig,
    workers: int,
    student: tuple[IntentModel, Optimizers, Any, torch.Generator],
    data: Dataset,
    bar: Any,
) -> dict[str, Any]:
    """Round ``r`` of the warm start: its episodes collected (by the teacher with
    probability ``beta_decay ** r``) into ``data``, then the student (``(model,
    optimizers, L_pred graph or None, generator)``) fitted to all of ``data``; returns the
    round's statistics."""
    model, optimizers, pred_graph, generator = student
    beta = teach.beta_decay**r
    seeds = TrainingSeeds(config.seed, TEACHER_STREAM + r)
    jobs = [(seeds.next(), beta, (config.seed, r, k)) for k in range(teach.episodes_per_round)]
    outcomes: list[str] = []
    model.eval()
    for ep in _episodes(jobs, workers):
        outcomes.append(str(ep.pop("outcome")))
        for key, value in ep.items():
            getattr(data, key).append(value)
        bar.update(1)
        bar.set_postfix(round=r, succ=f"{outcomes.count('success') / len(outcomes):.2f}")
    model.train()
    stats: dict[str, Any] = {
        "round": r,
        "beta": beta,
        "episodes": len(outcomes),
        "success_rate": outcomes.count("success") / len(outcomes),
        "decisions": data.n_decisions,
        "label_counts": np.bincount(data.cat("labels")[data.cat("decision")], minlength=5).tolist(),
    }
    if pred_graph is not None:
        hist = data.cat("hist")
        job = PredictorJob(
            hist=hist,
            hist_mask=data.cat("hist_mask"),
            future=data.cat("future"),
            future_mask=data.cat("future_mask"),
            sv_present=data.cat("present"),
            perms=[
                torch.randperm(len(hist), generator=generator) for _ in range(teach.pred_epochs)
            ],
            seed=int(torch.randint(0, 2**62, (1,), generator=generator)),
            batch_size=config.batch_size,
            max_svs=config.pred_max_svs,
            max_grad_norm=config.max_grad_norm,
        )
        pred_losses = run_predictor_steps(model, optimizers.pred, pred_graph, job)
        stats["teacher/loss_pred"] = float(np.mean(pred_losses[-20:]))
    stats.update(fit_policy(model, data, teach, (optimizers.actor, optimizers.critic), generator))
    return stats


def _load_rounds(
    state_path: Path,
    teach: TeacherConfig,
    config: JointPPOConfig,
    model: IntentModel,
    optimizers: Optimizers,
    generator: torch.Generator,
) -> tuple[Dataset, list[dict[str, Any]]]:
    """``(data, history)`` of the rounds ``state_path`` holds, the student, its optimizers
    and the generator put back as they were after them, if it was saved with these settings
    (more rounds may follow); else empty ones, everything left as it is."""
    if state_path.is_file():
        saved = torch.load(state_path, weights_only=False)
        same = {**saved["teach"], "rounds": teach.rounds} == dataclasses.asdict(teach)
        if same and _same_config(saved["config"], config):
            model.load_state_dict(saved["model"])
            for opt, key in zip(optimizers, ("pred", "actor", "critic"), strict=True):
                opt.load_state_dict(saved["optimizers"][key])
            generator.set_state(saved["generator"])
            return Dataset(**saved["data"]), saved["history"]
    return Dataset(), []


def _save_rounds(
    state_path: Path,
    teach: TeacherConfig,
    config: JointPPOConfig,
    model: IntentModel,
    optimizers: Optimizers,
    data: Dataset,
    history: list[dict[str, Any]],
    generator: torch.Generator,
) -> None:
    """The warm start's state after a finished round (what :func:`_load_rounds` reads)."""
    torch.save(
        {
            "teach": dataclasses.asdict(teach),
            "config": config.to_dict(),
            "model": model.state_dict(),
            "optimizers": {
                "pred": optimizers.pred.state_dict(),
                "actor": optimizers.actor.state_dict(),
                "critic": optimizers.critic.state_dict(),
            },
            "data": dataclasses.asdict(data),
            "history": history,
            "generator": generator.get_state(),
        },
        state_path,
    )


def teacher_config(teacher: dict[str, Any], scenario: str) -> TeacherConfig:
    """The :class:`TeacherConfig` of a method's ``teacher`` fields on ``scenario``: a
    field given as a mapping ``{scenario: value, "default": value}`` takes the
    scenario's entry, else its ``default``.

    :raises ValueError: a mapping with neither the scenario nor a ``default``.
    """
    fields = {}
    for name, value in teacher.items():
        if isinstance(value, dict):
            if scenario not in value and "default" not in value:
                raise ValueError(f"teacher {name}: no entry for {scenario} and no default")
            value = value.get(scenario, value.get("default"))
        fields[name] = value
    return TeacherConfig(**fields)


def warm_started(
    config: JointPPOConfig,
    teacher: dict[str, Any] | None,
    run_dir: str | Path,
    progress: bool = True,
    workers: int = 1,
) -> JointPPOConfig:
    """``config`` as joint PPO trains it for a method with a ``teacher``
    (:attr:`~intent_decision.methods.Method.teacher`, :func:`teacher_config`): the
    student warm-started first into ``<run_dir>/teacher.pt`` (resuming after its last
    finished round; nothing collected again once all are done), ``init_checkpoint`` set
    to it. ``teacher`` None: ``config`` unchanged."""
    if teacher is None:
        return config
    student = warm_start(
        config,
        teacher_config(teacher, config.scenario),
        Path(run_dir) / TEACHER_NAME,
        progress,
        workers=workers,
    )
    return dataclasses.replace(config, init_checkpoint=str(student))
