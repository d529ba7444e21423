"""Joint learning of the spectrum attention net and the PPO planner (paper Algorithm 1).

Per iteration k:

1. collect ``n_envs × n_steps`` transitions with the current predictor and policy
   (:class:`~intent_decision.learning.rollout.RolloutCollector`, by default one per core in
   a :class:`~intent_decision.learning.collectors.ParallelCollector`): intentions ``P_t`` are
   predicted from every SV's history, the policy samples ``a_t`` from ``(S_t, P_t)``,
   and ``(S_t, P_t, a_t, r_t, S_{t+1})`` plus the histories are stored;
2. compute returns and GAE advantages with V_φ (truncation bootstraps, termination
   does not), and the prediction targets (the same SVs' kinematics over [t+1, t+H]);
3. for each epoch ``e < E`` and minibatch ``b``:

   a. re-predict ``P`` for the minibatch's SV histories, decode it with the trajectory
      decoder + ISTFT and update the spectrum attention net (and decoder) by ``L_pred``
      (own Adam, ``pred_lr``);
   b. update the actor θ by the PPO-clip objective (eq. 8) on the *stored, detached*
      ``P_t`` (the paper's Remark: the predictor gets no gradient from the policy loss,
      and the old/new ratio is taken on identical inputs);
   c. fit the critic φ by MSE to the returns (own Adam).

   The three parts have separate parameters and optimizers and (b, c) read only the
   stored ``P``, so no step depends on another's result: the order a-b-c inside a
   minibatch is immaterial, and the steps a of all minibatches run in a subprocess
   (:mod:`~intent_decision.learning.predictor_worker`), over the same minibatches,
   while b and c run here (:meth:`JointPPO.update`). With
   ``method="ppo_ablation"`` step 3a is skipped and the policy sees no intentions:
   plain PPO, same code.

Checkpoints and exact resume. Every ``checkpoint_every`` updates the learner writes
``checkpoints/step_<global_step>.pt`` and ``checkpoints/latest.pt``, both with the whole
training state: weights, the three Adam states (the predictor's fetched from its
subprocess), counters and seed counts in ``training``, and ``training["resume_state"]``
(:func:`pack_state`): the generators of python ``random``, numpy's global one, torch's
(learner and predictor subprocess), every env's
:class:`~intent_decision.learning.rollout.EnvState` (the env mid-episode, its seed stream,
histories, held maneuver, plan check) and the last episodes of the progress bar. A run
resumed from it (:meth:`JointPPO._load_resume`, then :meth:`JointPPO.train`) continues
exactly: with the same config and env layout (same split of the envs) it ends with the
same weights and the same ``metrics.csv`` as the run never interrupted (wall-clock
columns ``time`` and ``charts/sps`` aside), the rows logged after the checkpoint being
dropped before the resumed ones are appended.
"""

from __future__ import annotations

import io
import os
import pickle
import random
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.learning import MetricsLogger
from intent_decision.learning.collectors import SlicedCollector, make_collector
from intent_decision.learning.config import METHODS, JointPPOConfig, dump_config
from intent_decision.learning.predictor_worker import (
    PredictorJob,
    PredictorWorker,
    clip_grad_norms_,
    run_predictor_steps,
    subprocess_supported,
    warm_loss_graph,
)
from intent_decision.learning.rollout import (
    EnvFactory,
    EpisodeRecord,
    RolloutBuffer,
    scenario_env_factory,
)
from intent_decision.models.checkpoint import load_checkpoint, save_checkpoint
from intent_decision.models.networks import N_PLAN, IntentModel, with_plan
from intent_decision.models.traced import TracedGraphs, latest_sample


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch; deterministic torch algorithms (warn-only)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


RESUME_STATE_VERSION = 1
"""Version of the ``training["resume_state"]`` layout (:meth:`JointPPO._training_state`)."""


def pack_state(state: Any) -> torch.Tensor:
    """``state`` pickled into a uint8 tensor: checkpoints stay loadable with
    ``torch.load(weights_only=True)`` (:func:`~intent_decision.models.checkpoint.load_checkpoint`),
    which reads it as an opaque tensor."""
    buf = io.BytesIO()
    pickle.dump(state, buf, protocol=pickle.HIGHEST_PROTOCOL)
    return torch.frombuffer(bytearray(buf.getvalue()), dtype=torch.uint8)


def unpack_state(packed: torch.Tensor) -> Any:
    """The object :func:`pack_state` packed (unpickled: read only checkpoints of your own
    runs, as ``--resume`` does)."""
    return pickle.loads(packed.numpy().tobytes())


def ppo_clip_loss(
    new_logprob: torch.Tensor, old_logprob: torch.Tensor, advantages: torch.Tensor, clip: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Negated PPO-clip objective (eq. 8) with its diagnostics.

    ``L = −mean(min(r A, clip(r, 1−ε, 1+ε) A))``, ``r = exp(new − old)``.

    :return: ``(loss, approx_kl, clipfrac)``; ``approx_kl = mean((r − 1) − log r)``.
    """
    log_ratio = new_logprob - old_logprob
    ratio = log_ratio.exp()
    surr1 = ratio * advantages
    surr2 = torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * advantages
    loss = -torch.min(surr1, surr2).mean()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip).float().mean()
    return loss, approx_kl, clipfrac


POLICY_STATS = (
    "losses/policy",
    "losses/value",
    "losses/entropy",
    "losses/approx_kl",
    "losses/clipfrac",
)
"""Names of the diagnostics :class:`PolicyLoss` returns, in order."""


class PolicyLoss(nn.Module):
    """The actor's and critic's loss on one minibatch (Algorithm 1's policy and value
    steps): ``L_clip − c_ent · entropy + c_v · MSE(V, returns)``, on the stored, detached
    intentions.

    Actor and critic have disjoint parameters, so one backward of the sum gives each
    exactly the gradient of its own loss. Returns ``(loss, stats)``, ``stats`` being the
    :data:`POLICY_STATS` as one tensor.
    """

    def __init__(self, model: IntentModel, config: JointPPOConfig) -> None:
        super().__init__()
        self.model = model
        self.clip, self.norm_adv = float(config.clip_coef), bool(config.norm_adv)
        self.ent_coef, self.vf_coef = float(config.ent_coef), float(config.vf_coef)

    def forward(
        self,
        states: torch.Tensor,
        intentions: torch.Tensor,
        actions: torch.Tensor,
        old_logprob: torch.Tensor,
        advantages: torch.Tensor,
        returns: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        logits, values = self.model.logits_and_value(states, intentions)
        logp_all = torch.log_softmax(logits, dim=-1)
        new_logp = logp_all.gather(1, actions.unsqueeze(1)).squeeze(1)
        entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
        adv = advantages
        if self.norm_adv and adv.shape[0] > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg_loss, approx_kl, clipfrac = ppo_clip_loss(new_logp, old_logprob, adv, self.clip)
        v_loss = ((values - returns) ** 2).mean()
        loss = (pg_loss - self.ent_coef * entropy) + self.vf_coef * v_loss
        return loss, torch.stack([pg_loss, v_loss, entropy, approx_kl, clipfrac]).detach()


def make_optimizers(
    model: IntentModel, config: JointPPOConfig
) -> tuple[torch.optim.Adam, torch.optim.Adam, torch.optim.Adam]:
    """Own Adam for predictor(+decoder), actor and critic (``fused``: one C++ kernel per
    step over all tensors of a group instead of a Python loop over them)."""
    return (
        torch.optim.Adam(model.predictor_parameters(), lr=config.pred_lr, fused=True),
        torch.optim.Adam(model.actor.parameters(), lr=config.learning_rate, fused=True),
        torch.optim.Adam(model.critic.parameters(), lr=config.learning_rate, fused=True),
    )


def _scenario_info(scenario: str) -> tuple[int, float, StateMatrixConfig]:
    """``(n_svs, dt, state_matrix_config)`` of a registered scenario."""
    from intent_decision.scenarios import get_scenario

    sc = get_scenario(scenario)
    sm = getattr(sc, "state_matrix", None) or StateMatrixConfig()
    return int(sc.n_svs), 1.0 / float(sc.policy_frequency), sm


class JointPPO:
    """The learner. ``JointPPO(config, run_dir).train()`` returns the final checkpoint path.

    :param config: the run config.
    :param run_dir: output directory (created).
    :param env_factory: builds one env (default: the scenario's ``make_env``).
    :param env_overrides: scenario overrides for the default factory (e.g. ``duration``).
    :param resume: continue from ``<run_dir>/checkpoints/latest.pt``.
    """

    def __init__(
        self,
        config: JointPPOConfig,
        run_dir: str | Path,
        *,
        env_factory: EnvFactory | None = None,
        env_overrides: dict[str, Any] | None = None,
        resume: bool = False,
        tensorboard: bool = True,
    ) -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        n_svs, dt, sm = _scenario_info(config.scenario)
        self.state_matrix_config = sm
        self.env_factory = env_factory or scenario_env_factory(
            config.scenario, **config.reward, **(env_overrides or {})
        )
        self.resume = resume
        self.tensorboard = tensorboard
        seed_everything(config.seed)
        self.model = IntentModel(config.model_config(n_svs, dt))
        self.pred_opt, self.actor_opt, self.critic_opt = make_optimizers(self.model, config)
        self.global_step = 0
        self.n_updates = 0
        self.n_episodes = 0
        self.seeds_used: list[int] = []
        self.history: list[dict[str, float]] = []
        self._pred_worker: PredictorWorker | None = None
        self._collector: SlicedCollector | None = None
        self._recent: list[EpisodeRecord] = []  # the last episodes (progress bar)
        self._resume_state: dict[str, Any] | None = None  # what train() restores
        if resume:
            self._load_resume()
        elif config.init_checkpoint:
            init = load_checkpoint(config.init_checkpoint, config.scenario)
            if init.model_config != self.model.config:
                raise ValueError(
                    f"init_checkpoint {config.init_checkpoint} has another model config"
                )
            self.model.load_state_dict(init.model.state_dict())

    # ------------------------------------------------------------------ checkpoints
    def _optimizers(self) -> dict[str, Any]:
        worker = getattr(self, "_pred_worker", None)
        if worker is not None:  # the subprocess owns the predictor's Adam state
            self.pred_opt.load_state_dict(worker.optimizer_state())
        return {
            "pred": self.pred_opt.state_dict(),
            "actor": self.actor_opt.state_dict(),
            "critic": self.critic_opt.state_dict(),
        }

    def save(
        self,
        path: Path,
        with_optimizers: bool = True,
        resume_state: torch.Tensor | None = None,
    ) -> Path:
        """Write a checkpoint: weights and ``training`` metadata, the optimizers' states
        if ``with_optimizers``, and ``resume_state`` (:meth:`_packed_training_state`)
        under ``training["resume_state"]`` if given."""
        training: dict[str, Any] = {
            "global_step": self.global_step,
            "n_updates": self.n_updates,
            "episodes": self.n_episodes,
            "seed": self.config.seed,
            "seeds_used": list(self.seeds_used),
            "config": self.config.to_dict(),
            "saved_at": time.time(),
            "torch_rng_state": torch.get_rng_state(),
        }
        if resume_state is not None:
            training["resume_state"] = resume_state
        return save_checkpoint(
            path,
            self.model,
            scenario=self.config.scenario,
            method=self.config.method,
            state_matrix=self.state_matrix_config,
            inference={"torch_threads": 1, "decode_at_inference": self.config.decode_at_inference},
            training=training,
            optimizers=self._optimizers() if with_optimizers else None,
        )

    def _training_state(self) -> dict[str, Any]:
        """What a resume restores beyond weights, optimizers and counters (module doc):
        the random generators, every env's state and the recent episodes."""
        assert self._collector is not None
        worker = self._pred_worker
        return {
            "version": RESUME_STATE_VERSION,
            "python_random": random.getstate(),
            "numpy_random": np.random.get_state(),
            "torch_rng": torch.get_rng_state(),
            "predictor_rng": None if worker is None else worker.rng_state(),
            "envs": self._collector.env_states(),
            "recent": list(self._recent),
        }

    def _packed_training_state(self) -> torch.Tensor:
        return pack_state(self._training_state())

    def _checkpoint(self, periodic: bool) -> None:
        """``latest.pt`` (and, ``periodic``, ``step_<global_step>.pt``) with the whole
        training state, from which a resumed run continues exactly."""
        state = self._packed_training_state()
        if periodic:
            self.save(self.ckpt_dir / f"step_{self.global_step}.pt", resume_state=state)
        self.save(self.ckpt_dir / "latest.pt", resume_state=state)

    def _load_resume(self) -> None:
        """Weights, optimizers and counters from ``checkpoints/latest.pt``; its resume
        state (generators, envs) is kept for :meth:`train` to restore once the envs
        exist."""
        path = self.ckpt_dir / "latest.pt"
        if not path.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {path}")
        ckpt = load_checkpoint(path, self.config.scenario)
        if ckpt.model_config != self.model.config:
            raise ValueError(f"--resume: {path} was trained with another model config")
        self.model.load_state_dict(ckpt.model.state_dict())
        if ckpt.optimizers:
            self.pred_opt.load_state_dict(ckpt.optimizers["pred"])
            self.actor_opt.load_state_dict(ckpt.optimizers["actor"])
            self.critic_opt.load_state_dict(ckpt.optimizers["critic"])
        tr = ckpt.training
        self.global_step = int(tr.get("global_step", 0))
        self.n_updates = int(tr.get("n_updates", 0))
        self.n_episodes = int(tr.get("episodes", 0))
        self.seeds_used = [int(s) for s in tr.get("seeds_used", [])]
        self._resume_state = _resume_state(tr, path)
        self._recent = list(self._resume_state.get("recent", [])) if self._resume_state else []

    def _restore(self, collector: SlicedCollector) -> None:
        """Put the resume state back (the envs built, the predictor subprocess started):
        every env where it stood, then the generators as they were at the checkpoint."""
        state, self._resume_state = self._resume_state, None
        if state is None:
            return
        envs = state.get("envs")
        if envs is not None and len(envs) == self.config.n_envs:
            collector.load_env_states(envs)
            self.seeds_used = list(collector.seeds_used)
        elif envs is not None:
            warnings.warn(
                f"--resume: the checkpoint has {len(envs)} envs, the config "
                f"{self.config.n_envs}: new episodes start (the resume is not exact)",
                stacklevel=3,
            )
        if "python_random" in state:
            random.setstate(state["python_random"])
        if "numpy_random" in state:
            np.random.set_state(state["numpy_random"])
        torch.set_rng_state(state["torch_rng"])
        if self._pred_worker is not None and state.get("predictor_rng") is not None:
            self._pred_worker.set_rng_state(state["predictor_rng"])

    # ----------------------------------------------------------------------- update
    def update(self, buf: RolloutBuffer) -> dict[str, float]:
        """Algorithm 1 lines 17-25 on one finalised rollout; returns mean losses."""
        cfg = self.config
        T, E = buf.n_steps, buf.n_envs
        n = T * E

        def flat(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a.reshape(n, *a.shape[2:])))

        S, P = flat(buf.states), flat(buf.intentions)
        A, old_logp = flat(buf.actions), flat(buf.logprobs)
        adv_all, ret_all = flat(buf.advantages), flat(buf.returns)
        decided = None if buf.decision is None or buf.decision.all() else flat(buf.decision)
        model = self.model
        actor_params, critic_params = (
            list(model.actor.parameters()),
            list(model.critic.parameters()),
        )
        # the same minibatches (Algorithm 1) for the predictor and the policy
        perms = [torch.randperm(n) for _ in range(cfg.n_epochs)]
        # eager, not traced: TorchScript's optimised backward of this loss (from its second
        # call on) gave wrong actor gradients, and tracing saved only ~3% of the update
        policy_loss = PolicyLoss(model, cfg)
        stats: list[torch.Tensor] = []

        # (a) predictor by L_pred: own parameters and optimizer, and the policy sees the
        # stored, detached P, so (a) and (b, c) are independent; with a worker (a) runs
        # in its subprocess while (b, c) run here (see predictor_worker)
        job = None
        if cfg.use_intentions:
            job = PredictorJob(
                hist=flat(buf.hist).numpy(),
                hist_mask=flat(buf.hist_mask).numpy(),
                future=flat(buf.future).numpy(),
                future_mask=flat(buf.future_mask).numpy(),
                sv_present=flat(buf.sv_present).numpy(),
                perms=perms,
                seed=int(torch.randint(0, 2**62, (1,))),
                batch_size=cfg.batch_size,
                max_svs=cfg.pred_max_svs,
                max_grad_norm=cfg.max_grad_norm,
            )
        worker = getattr(self, "_pred_worker", None)
        if job is not None and worker is not None:
            worker.submit(job)
        try:
            # (b) policy by PPO-clip on the stored (detached) intentions, (c) value by MSE
            for perm in perms:
                stop = False
                if decided is not None:  # held steps are no transitions of the policy's
                    perm = perm[decided[perm]]
                # the epoch's order gathered once; a minibatch is then a contiguous slice
                epoch = [x.index_select(0, perm) for x in (S, P, A, old_logp, adv_all, ret_all)]
                for start in range(0, len(perm), cfg.batch_size):
                    loss, mb_stats = policy_loss(
                        *(x[start : start + cfg.batch_size] for x in epoch)
                    )
                    for p_ in (*actor_params, *critic_params):
                        p_.grad = None
                    loss.backward()
                    clip_grad_norms_([actor_params, critic_params], cfg.max_grad_norm)
                    self.actor_opt.step()
                    self.critic_opt.step()
                    stats.append(mb_stats)
                    if cfg.target_kl is not None and float(mb_stats[3]) > cfg.target_kl:
                        stop = True
                        break
                if stop:
                    break
        finally:
            pred_losses = worker.result() if job is not None and worker is not None else None
        if job is not None and worker is None:
            pred_loss = getattr(self, "_pred_loss", None)
            if pred_loss is None or pred_loss.module.predictor is not model.predictor:
                # warmed as in the subprocess: the same graph runs, the same numbers
                pred_loss = self._pred_loss = warm_loss_graph(model, cfg.pred_max_svs)
            pred_losses = run_predictor_steps(model, self.pred_opt, pred_loss, job)
        means = torch.stack(stats).double().mean(0).tolist()
        result = dict(zip(POLICY_STATS, means, strict=True))
        if pred_losses:
            result["losses/pred"] = float(np.mean(np.asarray(pred_losses, np.float64)))
        return result

    # ------------------------------------------------------------------------ train
    def train(self) -> Path:
        """Run until ``total_timesteps``; returns the path of ``final.pt``.

        A resumed learner first puts its checkpoint's envs and generators back and drops
        the ``metrics.csv`` rows logged after that checkpoint (module doc)."""
        from tqdm import tqdm

        cfg = self.config
        self.run_dir.mkdir(parents=True, exist_ok=True)
        dump_config(cfg, self.run_dir / "config.yaml")
        # 0: all cores, shared by the predictor subprocess and the policy update if any
        update_threads = cfg.torch_threads or max(
            1, (os.cpu_count() or 1) // (2 if cfg.use_intentions else 1)
        )
        torch.set_num_threads(1)
        if cfg.use_intentions and cfg.pred_subprocess and subprocess_supported():
            # forked first: before the logger's and the envs' threads and pipes exist
            self._pred_worker = PredictorWorker(
                self.model, self.pred_opt, update_threads, cfg.pred_max_svs
            )
        collector = make_collector(  # forks too: before the logger's threads
            self.env_factory,
            cfg.n_envs,
            self.model,
            self.state_matrix_config,
            cfg.seed,
            self.seeds_used,
            layout=cfg.env_layout,
        )
        self._collector = collector
        logger: MetricsLogger | None = None
        pbar = tqdm(
            total=cfg.total_timesteps,
            initial=min(self.global_step, cfg.total_timesteps),
            disable=not cfg.progress_bar,
            unit="step",
            dynamic_ncols=True,
        )
        try:
            self._restore(collector)
            logger = MetricsLogger(
                self.run_dir,
                tensorboard=self.tensorboard,
                append=self.resume,
                resume_step=self.global_step if self.resume else None,
            )
            start_time, start_step = time.time(), self.global_step
            checkpointed = False
            while self.global_step < cfg.total_timesteps:
                self._iteration(collector, logger, pbar, update_threads, start_time, start_step)
                checkpointed = bool(cfg.checkpoint_every) and (
                    self.n_updates % cfg.checkpoint_every == 0
                )
                if checkpointed:
                    self._checkpoint(periodic=True)
            if not checkpointed:  # latest.pt as the run ends (already, if just written)
                self._checkpoint(periodic=False)
            final = self.save(self.run_dir / "final.pt", with_optimizers=False)
        finally:
            pbar.close()
            collector.close()
            self._collector = None
            if logger is not None:
                logger.close()
            if self._pred_worker is not None:
                self._pred_worker.close()
                self._pred_worker = None
        return final

    def _iteration(
        self,
        collector: SlicedCollector,
        logger: MetricsLogger,
        pbar: Any,
        update_threads: int,
        start_time: float,
        start_step: int,
    ) -> None:
        """One iteration of Algorithm 1: a rollout, an update, its metrics row."""
        cfg = self.config
        torch.set_num_threads(1)  # the envs use the other core(s) while collecting
        self.model.eval()
        t_collect = time.perf_counter()
        buf, episodes = collector.collect(cfg.n_steps)
        t_update = time.perf_counter()
        self.seeds_used = list(collector.seeds_used)
        self.global_step += cfg.n_steps * cfg.n_envs
        buf.finalize(cfg.gamma, cfg.gae_lambda)
        torch.set_num_threads(update_threads)
        self.model.train()
        losses = self.update(buf)
        t_done = time.perf_counter()
        self.n_updates += 1
        self.n_episodes += len(episodes)
        self._recent = (self._recent + episodes)[-20:]
        elapsed = time.time() - start_time
        metrics: dict[str, Any] = {
            "time": elapsed,
            "charts/episodes": self.n_episodes,
            "charts/sps": (self.global_step - start_step) / max(elapsed, 1e-9),
            # TensorBoard only (not CSV columns): where this iteration's time went
            "perf/collect_s": t_update - t_collect,
            "perf/update_s": t_done - t_update,
            **losses,
        }
        if episodes:
            metrics["charts/episodic_return"] = float(np.mean([e.ret for e in episodes]))
            metrics["charts/episodic_length"] = float(np.mean([e.length for e in episodes]))
            metrics["charts/success_rate"] = float(
                np.mean([e.outcome == "success" for e in episodes])
            )
        logger.log(self.global_step, metrics)
        self.history.append({"global_step": self.global_step, **metrics})
        pbar.update(cfg.n_steps * cfg.n_envs)
        pbar.set_postfix(self._postfix(losses))

    def _postfix(self, losses: dict[str, float]) -> dict[str, Any]:
        """The progress bar's summary: episodes, recent success and return, losses."""
        post: dict[str, Any] = {"ep": self.n_episodes}
        recent = self._recent
        if recent:
            post["succ"] = f"{np.mean([e.outcome == 'success' for e in recent]):.2f}"
            post["ret"] = f"{np.mean([e.ret for e in recent]):.2f}"
        for key in ("losses/pred", "losses/policy", "losses/value"):
            if key in losses:
                post[key.split("/")[1]] = f"{losses[key]:.3g}"
        return post


def _resume_state(training: dict[str, Any], path: Path) -> dict[str, Any] | None:
    """The resume state of a checkpoint's ``training`` dict (:meth:`JointPPO._training_state`).
    A checkpoint of an earlier version has only the torch generator's state, and so has
    one whose state this code cannot read (saved by other versions of the classes in it):
    the envs then start new episodes from their seed counts (a warning says so)."""
    fallback = {"torch_rng": training["torch_rng_state"]} if "torch_rng_state" in training else None
    if "resume_state" not in training:
        return fallback
    try:
        state = unpack_state(training["resume_state"])
    except Exception as exc:  # classes changed since: what pickle stored no longer fits
        warnings.warn(
            f"--resume: {path}: unreadable resume state ({exc}); new episodes start "
            "(the resume is not exact)",
            stacklevel=4,
        )
        return fallback
    if not isinstance(state, dict) or state.get("version") != RESUME_STATE_VERSION:
        warnings.warn(
            f"--resume: {path}: resume state of another version; new episodes start "
            "(the resume is not exact)",
            stacklevel=4,
        )
        return fallback
    return state


def train_joint_ppo(
    config: JointPPOConfig, run_dir: str | Path, resume: bool = False, **kwargs: Any
) -> Path:
    """Convenience wrapper: ``JointPPO(config, run_dir, resume=resume).train()``."""
    return JointPPO(config, run_dir, resume=resume, **kwargs).train()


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
    from intent_decision.features.state_matrix import state_matrix
    from intent_decision.features.trajectory_buffer import TrajectoryBuffer
    from intent_decision.models.agent import ManeuverHold

    items = sorted(batch, key=lambda d: (d["episode"], d["step"]))
    cfg = model.config
    T = len(items)
    if cfg.plan_features and scenario is None:
        raise ValueError("a plan_features model's transitions need the scenario")
    buf = RolloutBuffer.allocate(T, 1, cfg.n_svs, cfg.horizon, cfg.intention_dim, cfg.plan_features)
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
    return buf


def _recorded_plans(
    model: IntentModel, buf: RolloutBuffer, items: list[dict[str, Any]], scenario: str
) -> np.ndarray:
    """The plan features ``(T, N_PLAN)`` of a one-env buffer of recorded transitions: per
    episode, the candidates' checks on the decoded futures (constant velocity alone without
    the predictor), tracking the recorded maneuvers."""
    from intent_decision.planning.shield import plan_checker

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
    if ckpt.method in METHODS:
        saved["method"] = ckpt.method
    saved["scenario"] = ckpt.scenario
    config = JointPPOConfig.from_dict(saved)
    learner = JointPPO.__new__(JointPPO)
    learner.config = config
    learner.model = ckpt.model
    learner.state_matrix_config = ckpt.state_matrix
    learner.pred_opt, learner.actor_opt, learner.critic_opt = make_optimizers(ckpt.model, config)
    learner.global_step = int(ckpt.training.get("global_step", 0)) + len(batch)
    learner.n_updates = int(ckpt.training.get("n_updates", 0)) + 1
    learner.n_episodes = int(ckpt.training.get("episodes", 0))
    learner.seeds_used = list(ckpt.training.get("seeds_used", []))
    buf = buffer_from_transitions(ckpt.model, ckpt.state_matrix, batch, ckpt.scenario)
    buf.finalize(config.gamma, config.gae_lambda)
    ckpt.model.train()
    learner.update(buf)
    ckpt.model.eval()
    ckpt.training.update(global_step=learner.global_step, n_updates=learner.n_updates)
    return learner.save(Path(output_dir) / f"update_{int(update_index)}.pt", with_optimizers=False)
