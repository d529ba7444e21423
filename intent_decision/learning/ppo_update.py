"""The joint update of Algorithm 1 (lines 17-25) on one finalised rollout: :class:`JointUpdate`.

For each epoch ``e < E`` and minibatch ``b`` (the same minibatches for all three parts):

a. the spectrum attention net (and trajectory decoder) by the prediction loss ``L_pred``
   of the decoded futures (own Adam, ``pred_lr``;
   :func:`~intent_decision.learning.predictor_worker.run_predictor_steps`);
b. the actor θ by the PPO-clip objective (eq. 8, :func:`ppo_clip_loss`) on the *stored,
   detached* intentions ``P_t`` (the paper's Remark: the predictor gets no gradient from
   the policy loss, and the old/new ratio is taken on identical inputs), with the entropy
   bonus;
c. the critic φ by MSE to the returns (own Adam).

(b) and (c) are one backward of :class:`PolicyLoss` (disjoint parameters). The three parts
have separate parameters and optimizers and (b, c) read only the stored ``P``, so no step
depends on another's result: with a
:class:`~intent_decision.learning.predictor_worker.PredictorWorker` the steps (a) of all
minibatches run in its subprocess while (b, c) run here, else after them here; the same
numbers either way. Without intentions (``method="ppo_ablation"``) step (a) is skipped.

The update returns its diagnostics under the names of ``metrics.csv``
(:data:`POLICY_STATS`, ``losses/pred``), means over its minibatches.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from intent_decision.learning.config import JointPPOConfig
from intent_decision.learning.predictor_worker import (
    PredictorJob,
    PredictorWorker,
    clip_grad_norms_,
    run_predictor_steps,
    warm_loss_graph,
)
from intent_decision.learning.rollout import RolloutBuffer
from intent_decision.models.networks import IntentModel
from intent_decision.models.traced import PredictionLossGraph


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


class Optimizers(NamedTuple):
    """The three Adams of the joint update (unpack as ``pred, actor, critic``)."""

    pred: torch.optim.Adam
    """Spectrum attention net and trajectory decoder (``pred_lr``)."""
    actor: torch.optim.Adam
    """Actor θ (``learning_rate``)."""
    critic: torch.optim.Adam
    """Critic φ (``learning_rate``)."""


def make_optimizers(model: IntentModel, config: JointPPOConfig) -> Optimizers:
    """Own Adam for predictor(+decoder), actor and critic (``fused``: one C++ kernel per
    step over all tensors of a group instead of a Python loop over them)."""
    return Optimizers(
        torch.optim.Adam(model.predictor_parameters(), lr=config.pred_lr, fused=True),
        torch.optim.Adam(model.actor.parameters(), lr=config.learning_rate, fused=True),
        torch.optim.Adam(model.critic.parameters(), lr=config.learning_rate, fused=True),
    )


def _flat(buf: RolloutBuffer, a: np.ndarray) -> torch.Tensor:
    """A ``(T, E, ...)`` array of ``buf`` as a ``(T·E, ...)`` tensor (env index fastest)."""
    n = buf.n_steps * buf.n_envs
    return torch.from_numpy(np.ascontiguousarray(a.reshape(n, *a.shape[2:])))


class JointUpdate:
    """Algorithm 1's update (module doc): ``JointUpdate(model, config, optimizers)(buf)``
    updates ``model`` in place on the finalised rollout ``buf`` and returns its mean losses.

    :param model: the model updated (predictor, decoder, actor and critic).
    :param config: the run config (PPO and predictor hyper-parameters).
    :param optimizers: the three Adams (:func:`make_optimizers`; default: new ones).
    :param worker: runs the predictor's steps in its subprocess (its Adam is the worker's
        copy of ``optimizers.pred`` while it runs: :meth:`optimizer_states`); None: here,
        after the policy's. May be set or cleared between updates (:attr:`worker`).
    """

    def __init__(
        self,
        model: IntentModel,
        config: JointPPOConfig,
        optimizers: Optimizers | None = None,
        worker: PredictorWorker | None = None,
    ) -> None:
        self.model = model
        self.config = config
        self.optimizers = optimizers if optimizers is not None else make_optimizers(model, config)
        self.worker = worker
        self._pred_loss: PredictionLossGraph | None = None  # the in-process L_pred graph

    def optimizer_states(self) -> dict[str, Any]:
        """The three optimizers' state dicts (``pred``, ``actor``, ``critic``), the
        predictor's fetched from the worker's subprocess if one runs (it owns that state)."""
        pred, actor, critic = self.optimizers
        if self.worker is not None:
            pred.load_state_dict(self.worker.optimizer_state())
        return {
            "pred": pred.state_dict(),
            "actor": actor.state_dict(),
            "critic": critic.state_dict(),
        }

    def load_optimizer_states(self, states: dict[str, Any]) -> None:
        """Put back what :meth:`optimizer_states` returned (before a worker starts)."""
        for opt, key in zip(self.optimizers, ("pred", "actor", "critic"), strict=True):
            opt.load_state_dict(states[key])

    def __call__(self, buf: RolloutBuffer) -> dict[str, float]:
        """Algorithm 1 lines 17-25 on one finalised rollout; returns mean losses."""
        cfg = self.config
        n = buf.n_steps * buf.n_envs
        # the same minibatches (Algorithm 1) for the predictor and the policy
        perms = [torch.randperm(n) for _ in range(cfg.n_epochs)]
        # (a) predictor by L_pred: own parameters and optimizer, and the policy sees the
        # stored, detached P, so (a) and (b, c) are independent; with a worker (a) runs
        # in its subprocess while (b, c) run here (see predictor_worker)
        job = self._predictor_job(buf, perms) if cfg.use_intentions else None
        worker = self.worker if job is not None else None
        if worker is not None:
            worker.submit(job)
        try:
            stats = self._policy_steps(buf, perms)
        finally:
            pred_losses = worker.result() if worker is not None else None
        if job is not None and worker is None:
            pred_losses = self._predictor_steps(job)
        means = torch.stack(stats).double().mean(0).tolist()
        result = dict(zip(POLICY_STATS, means, strict=True))
        if pred_losses:
            result["losses/pred"] = float(np.mean(np.asarray(pred_losses, np.float64)))
        return result

    def _predictor_job(self, buf: RolloutBuffer, perms: list[torch.Tensor]) -> PredictorJob:
        """Step (a)'s inputs: the rollout's SV histories and targets, the minibatches, and
        the seed of the SV subsampling (drawn from torch's generator here)."""
        cfg = self.config
        return PredictorJob(
            hist=_flat(buf, buf.hist).numpy(),
            hist_mask=_flat(buf, buf.hist_mask).numpy(),
            future=_flat(buf, buf.future).numpy(),
            future_mask=_flat(buf, buf.future_mask).numpy(),
            sv_present=_flat(buf, buf.sv_present).numpy(),
            perms=perms,
            seed=int(torch.randint(0, 2**62, (1,))),
            batch_size=cfg.batch_size,
            max_svs=cfg.pred_max_svs,
            max_grad_norm=cfg.max_grad_norm,
        )

    def _predictor_steps(self, job: PredictorJob) -> list[float]:
        """Step (a) in this process, after the policy's steps."""
        model = self.model
        pred_loss = self._pred_loss
        if pred_loss is None or pred_loss.module.predictor is not model.predictor:
            # warmed as in the subprocess: the same graph runs, the same numbers
            pred_loss = self._pred_loss = warm_loss_graph(model, self.config.pred_max_svs)
        return run_predictor_steps(model, self.optimizers.pred, pred_loss, job)

    def _policy_steps(self, buf: RolloutBuffer, perms: list[torch.Tensor]) -> list[torch.Tensor]:
        """Steps (b) and (c): the actor by PPO-clip on the stored (detached) intentions,
        the critic by MSE, minibatch by minibatch (the epochs stop early past
        ``target_kl``); returns each minibatch's :data:`POLICY_STATS`."""
        cfg = self.config
        S, P = _flat(buf, buf.states), _flat(buf, buf.intentions)
        A, old_logp = _flat(buf, buf.actions), _flat(buf, buf.logprobs)
        adv_all, ret_all = _flat(buf, buf.advantages), _flat(buf, buf.returns)
        decided = None if buf.decision is None or buf.decision.all() else _flat(buf, buf.decision)
        actor_params = list(self.model.actor.parameters())
        critic_params = list(self.model.critic.parameters())
        _, actor_opt, critic_opt = self.optimizers
        # eager, not traced: TorchScript's optimised backward of this loss (from its second
        # call on) gave wrong actor gradients, and tracing saved only ~3% of the update
        policy_loss = PolicyLoss(self.model, cfg)
        stats: list[torch.Tensor] = []
        for perm in perms:
            if decided is not None:  # held steps are no transitions of the policy's
                perm = perm[decided[perm]]
            # the epoch's order gathered once; a minibatch is then a contiguous slice
            epoch = [x.index_select(0, perm) for x in (S, P, A, old_logp, adv_all, ret_all)]
            for start in range(0, len(perm), cfg.batch_size):
                loss, mb_stats = policy_loss(*(x[start : start + cfg.batch_size] for x in epoch))
                for p_ in (*actor_params, *critic_params):
                    p_.grad = None
                loss.backward()
                clip_grad_norms_([actor_params, critic_params], cfg.max_grad_norm)
                actor_opt.step()
                critic_opt.step()
                stats.append(mb_stats)
                if cfg.target_kl is not None and float(mb_stats[3]) > cfg.target_kl:
                    return stats
        return stats
