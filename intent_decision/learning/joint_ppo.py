"""Joint learning of the spectrum attention net and the PPO planner (paper Algorithm 1):
the learner, :class:`JointPPO`.

Per iteration k (:meth:`JointPPO._iteration`):

1. collect ``n_envs × n_steps`` transitions with the current predictor and policy
   (:class:`~intent_decision.learning.rollout.RolloutCollector`, by default one per core in
   a :class:`~intent_decision.learning.collectors.ParallelCollector`; the env layout's
   collector: :func:`~intent_decision.learning.collectors.make_collector`): intentions
   ``P_t`` are predicted from every SV's history, the policy samples ``a_t`` from
   ``(S_t, P_t)``, and ``(S_t, P_t, a_t, r_t, S_{t+1})`` plus the histories are stored;
2. compute returns and GAE advantages with V_φ (truncation bootstraps, termination
   does not), and the prediction targets (the same SVs' kinematics over [t+1, t+H]);
3. update for ``E`` epochs of minibatches: the spectrum attention net (and decoder) by
   ``L_pred``, the actor θ by the PPO-clip objective (eq. 8) on the *stored, detached*
   ``P_t``, the critic φ by MSE to the returns, each with its own Adam
   (:class:`~intent_decision.learning.ppo_update.JointUpdate`, which says why the order of
   the three is immaterial and how the predictor's steps run in a subprocess,
   :mod:`~intent_decision.learning.predictor_worker`, beside the policy's). With
   ``method="ppo_ablation"`` the predictor's steps are skipped and the policy sees no
   intentions: plain PPO, same code.

The ROS trainer node runs the same update on recorded transitions instead of a rollout
(:mod:`~intent_decision.learning.transitions`).

Checkpoints and exact resume. Every ``checkpoint_every`` updates the learner writes
``checkpoints/step_<global_step>.pt`` and ``checkpoints/latest.pt``, both with the whole
training state (:func:`~intent_decision.learning.learner_checkpoint.save_learner_checkpoint`):
weights, the three Adam states (the predictor's fetched from its subprocess), counters and
seed counts in ``training``, and ``training["resume_state"]``
(:func:`~intent_decision.learning.learner_checkpoint.pack_state`): the generators of python
``random``, numpy's global one, torch's (learner and predictor subprocess), every env's
:class:`~intent_decision.learning.rollout.EnvState` (the env mid-episode, its seed stream,
histories, held maneuver, plan check) and the last episodes of the progress bar. A run
resumed from it (:meth:`JointPPO._load_resume`, then :meth:`JointPPO.train`) continues
exactly: with the same config and env layout (same split of the envs) it ends with the
same weights and the same ``metrics.csv`` as the run never interrupted (wall-clock
columns ``time`` and ``charts/sps`` aside), the rows logged after the checkpoint being
dropped before the resumed ones are appended.
"""

from __future__ import annotations

import os
import random
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.learning import MetricsLogger
from intent_decision.learning.collectors import SlicedCollector, make_collector
from intent_decision.learning.config import JointPPOConfig, dump_config
from intent_decision.learning.learner_checkpoint import (
    RESUME_STATE_VERSION,
    pack_state,
    read_resume_state,
    save_learner_checkpoint,
)
from intent_decision.learning.ppo_update import JointUpdate, make_optimizers
from intent_decision.learning.predictor_worker import PredictorWorker, subprocess_supported
from intent_decision.learning.rollout import (
    EnvFactory,
    EpisodeRecord,
    RolloutBuffer,
    scenario_env_factory,
)
from intent_decision.models.checkpoint import load_checkpoint
from intent_decision.models.networks import IntentModel


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch; deterministic torch algorithms (warn-only)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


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
        self.updater = JointUpdate(self.model, config, make_optimizers(self.model, config))
        """The joint update of each iteration (with the predictor's subprocess in :meth:`train`)."""
        self.global_step = 0
        self.n_updates = 0
        self.n_episodes = 0
        self.seeds_used: list[int] = []
        self.history: list[dict[str, float]] = []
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
    def save(
        self,
        path: Path,
        with_optimizers: bool = True,
        resume_state: torch.Tensor | None = None,
    ) -> Path:
        """Write a checkpoint: weights and ``training`` metadata, the optimizers' states
        if ``with_optimizers``, and ``resume_state`` (:meth:`_packed_training_state`)
        under ``training["resume_state"]`` if given."""
        return save_learner_checkpoint(
            path,
            self.model,
            self.config,
            self.state_matrix_config,
            global_step=self.global_step,
            n_updates=self.n_updates,
            episodes=self.n_episodes,
            seeds_used=self.seeds_used,
            optimizers=self.updater.optimizer_states() if with_optimizers else None,
            resume_state=resume_state,
        )

    def _training_state(self) -> dict[str, Any]:
        """What a resume restores beyond weights, optimizers and counters (module doc):
        the random generators, every env's state and the recent episodes."""
        assert self._collector is not None
        worker = self.updater.worker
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
            self.updater.load_optimizer_states(ckpt.optimizers)
        tr = ckpt.training
        self.global_step = int(tr.get("global_step", 0))
        self.n_updates = int(tr.get("n_updates", 0))
        self.n_episodes = int(tr.get("episodes", 0))
        self.seeds_used = [int(s) for s in tr.get("seeds_used", [])]
        self._resume_state = read_resume_state(tr, path)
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
        worker = self.updater.worker
        if worker is not None and state.get("predictor_rng") is not None:
            worker.set_rng_state(state["predictor_rng"])

    # ----------------------------------------------------------------------- update
    def update(self, buf: RolloutBuffer) -> dict[str, float]:
        """Algorithm 1 lines 17-25 on one finalised rollout (:attr:`updater`); returns
        mean losses."""
        return self.updater(buf)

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
            self.updater.worker = PredictorWorker(
                self.model, self.updater.optimizers.pred, update_threads, cfg.pred_max_svs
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
            if self.updater.worker is not None:
                self.updater.worker.close()
                self.updater.worker = None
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
