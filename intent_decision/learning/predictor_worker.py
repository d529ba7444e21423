"""The predictor's half of a joint update (Algorithm 1, the ``L_pred`` step of every
minibatch), run in the learner's process or in a subprocess beside the policy's half.

Within one update the two halves share nothing but the minibatch order: the spectrum
attention net and trajectory decoder have their own parameters and Adam, and the policy
reads the *stored, detached* intentions of the rollout. So the predictor's steps can run
concurrently with the policy's. A thread does not do it: the policy's steps are mostly
Python dispatch holding the GIL, and a thread that needs the GIL back after each graph
call waits for it (measured: predictor steps 20x slower next to a busy Python thread).
:class:`PredictorWorker` therefore runs them in a forked process whose predictor and
decoder parameters are the learner's own tensors, moved to shared memory: its optimizer
steps write them in place, the learner reads them after :meth:`PredictorWorker.result`
(the next rollout is collected with the updated predictor, as in Algorithm 1). The
worker owns the predictor's Adam state while it runs; :meth:`PredictorWorker.optimizer_state`
fetches it for checkpoints. The worker draws from no global generator (a job brings the
seed of its own), but its torch generator is saved and restored with the checkpoints too
(:meth:`PredictorWorker.rng_state`, :meth:`PredictorWorker.set_rng_state`), so that a
resumed worker stands where the interrupted one stood.

Both paths run :func:`run_predictor_steps` on the same :class:`PredictorJob` (same
minibatches, same random generator), so they give the same numbers.
"""

from __future__ import annotations

import functools
import multiprocessing as mp
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from intent_decision.features.spectral import (
    constant_velocity_future,
    history_spectrogram,
    normalize_future,
    normalize_history,
)
from intent_decision.learning.workers import ForkedWorker, Handler
from intent_decision.models.networks import IntentModel
from intent_decision.models.traced import PredictionLossGraph


@dataclass
class PredictorJob:
    """The predictor's inputs of one update; arrays flattened over the rollout's
    ``n = T·E`` transitions (``N`` SV rows, horizon ``H``)."""

    hist: np.ndarray  # (n, N, H, 6) SV histories (world frame)
    hist_mask: np.ndarray  # (n, N, H) bool
    future: np.ndarray  # (n, N, H, 6) prediction targets (world frame)
    future_mask: np.ndarray  # (n, N, H) bool
    sv_present: np.ndarray  # (n, N) bool
    perms: list[torch.Tensor]  # per epoch, the transition order; minibatches are slices
    seed: int  # of the generator that subsamples SVs (``max_svs``)
    batch_size: int  # transitions per minibatch
    max_svs: int  # SV histories per step at most (0: all)
    max_grad_norm: float


def clip_grad_norms_(groups: list[list[torch.nn.Parameter]], max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_(group, max_norm)`` for each group separately (same
    arithmetic), with one ``_foreach_norm`` over the gradients of all groups."""
    grads = [[p.grad for p in group if p.grad is not None] for group in groups]
    norms = torch._foreach_norm([g for gs in grads for g in gs], 2.0)
    i = 0
    for gs in grads:
        if gs:
            total = torch.linalg.vector_norm(torch.stack(norms[i : i + len(gs)]), 2.0)
            torch._foreach_mul_(gs, torch.clamp(max_norm / (total + 1e-6), max=1.0))
        i += len(gs)


def run_predictor_steps(
    model: IntentModel,
    optimizer: torch.optim.Optimizer,
    loss_graph: PredictionLossGraph,
    job: PredictorJob,
) -> list[float]:
    """One ``L_pred`` step per epoch and minibatch of ``job``; returns the losses.

    The parameter-free preprocessing (spectrograms, tokens, normalised targets) runs
    once, for every (transition, SV) with a target; a minibatch then selects the rows
    of its transitions' SVs (a random subset of ``max_svs`` of them if there are more).
    """
    spectral = model.config.spectral
    hist, hmask = torch.from_numpy(job.hist), torch.from_numpy(job.hist_mask)
    fut, fmask = torch.from_numpy(job.future), torch.from_numpy(job.future_mask)
    n, n_svs = job.sv_present.shape
    has_target = torch.from_numpy(job.sv_present) & fmask.any(-1)  # (n, N)
    with torch.no_grad():
        sel = has_target.reshape(-1)
        h_sel, m_sel = (
            hist.reshape(-1, *hist.shape[2:])[sel],
            hmask.reshape(-1, hmask.shape[-1])[sel],
        )
        spec, frame_valid, ref = history_spectrogram(h_sel, m_sel, spectral)
        targets = normalize_future(fut.reshape(-1, *fut.shape[2:])[sel], ref, spectral)
        if model.config.residual_cv:  # the decoder learns the residual over constant velocity
            last = normalize_history(h_sel, m_sel, spectral)[0][:, -1]
            targets = targets - constant_velocity_future(last, spectral)
        target_mask = fmask.reshape(-1, fmask.shape[-1])[sel]
        tokens = model.predictor.tokens_input(spec, frame_valid)
        # row of the compact arrays for each (transition, SV), -1 where there is no target
        row_of = torch.full((n * n_svs,), -1, dtype=torch.long)
        row_of[sel] = torch.arange(int(sel.sum()))
        row_of = row_of.reshape(n, n_svs)
    params = model.predictor_parameters()
    gen = torch.Generator().manual_seed(job.seed)
    losses: list[torch.Tensor] = []
    for perm in job.perms:
        for start in range(0, n, job.batch_size):
            rows = row_of[perm[start : start + job.batch_size]].reshape(-1)
            rows = rows[rows >= 0]
            if 0 < job.max_svs < len(rows):
                rows = rows[torch.randperm(len(rows), generator=gen)[: job.max_svs]]
            if not len(rows):
                continue
            loss = loss_graph(
                tokens.index_select(0, rows),
                targets.index_select(0, rows),
                target_mask.index_select(0, rows),
            )
            for p in params:
                p.grad = None
            loss.backward()
            clip_grad_norms_([params], job.max_grad_norm)
            optimizer.step()
            losses.append(loss.detach())
    return [float(v) for v in losses]


def subprocess_supported() -> bool:
    """Whether :class:`PredictorWorker` can run here (it needs ``fork``: Linux)."""
    return sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()


def warm_loss_graph(model: IntentModel, rows: int) -> PredictionLossGraph:
    """A :class:`PredictionLossGraph` for ``rows`` SVs, traced and run forward and backward
    twice on dummy inputs (TorchScript optimises a graph on its first runs), so the
    first update does not pay for it. Parameters and optimizer are left untouched."""
    graph = PredictionLossGraph(model, rows)
    if rows > 0:
        pred = model.predictor
        tokens = torch.zeros(rows, pred.n_freq, pred.embed.in_features)
        target = torch.zeros(rows, model.config.horizon, 6)
        mask = torch.ones(rows, model.config.horizon, dtype=torch.bool)
        for _ in range(2):
            graph(tokens, target, mask).backward()
        for p in model.predictor_parameters():
            p.grad = None
    return graph


def _setup(
    model: IntentModel, optimizer: torch.optim.Optimizer, threads: int, rows: int
) -> tuple[Handler, None]:
    torch.set_num_threads(threads)
    model.train()
    # while the learner collects its first rollout
    loss_graph = warm_loss_graph(model, rows)

    def handle(cmd: str, arg: Any) -> Any:
        nonlocal loss_graph
        if cmd == "update":
            if loss_graph.rows != arg.max_svs:
                loss_graph = warm_loss_graph(model, arg.max_svs)
            return run_predictor_steps(model, optimizer, loss_graph, arg)
        if cmd == "state":
            return optimizer.state_dict()
        if cmd == "rng_state":  # numpy: a pickled tensor would travel as a shared-memory handle
            return torch.get_rng_state().numpy().copy()
        if cmd == "set_rng_state":
            return torch.set_rng_state(torch.from_numpy(arg))
        raise ValueError(f"unknown command {cmd!r}")

    return handle, None


class PredictorWorker:
    """A forked process that runs the predictor's steps of each update.

    :param model: the learner's model; its predictor and decoder parameters are moved to
        shared memory (in place: every other holder of those tensors, e.g. the traced
        inference graphs, keeps seeing them).
    :param optimizer: the predictor's Adam; the worker continues from its state.
    :param threads: torch intra-op threads of the worker.
    :param rows: SV histories per step the jobs will use (``pred_max_svs``): the worker
        traces its loss graph for them as soon as it starts.
    """

    def __init__(
        self,
        model: IntentModel,
        optimizer: torch.optim.Optimizer,
        threads: int = 1,
        rows: int = 0,
    ):
        if not subprocess_supported():
            raise RuntimeError("the predictor subprocess needs the fork start method (Linux)")
        for p in model.predictor_parameters():
            p.share_memory_()
        self._worker = ForkedWorker(
            "the predictor subprocess",
            functools.partial(_setup, model, optimizer, int(threads), int(rows)),
            ready=False,
            start_method="fork",
        )
        self._pending = False

    def submit(self, job: PredictorJob) -> None:
        """Start the steps of ``job``; :meth:`result` waits for them."""
        if self._pending:
            raise RuntimeError("the predictor subprocess is still busy with an update")
        self._worker.send("update", job)
        self._pending = True

    def result(self) -> list[float]:
        """The losses of the submitted job, once its last optimizer step is done."""
        if not self._pending:
            raise RuntimeError("no predictor update was submitted")
        self._pending = False
        return self._worker.receive()

    def optimizer_state(self) -> dict[str, Any]:
        """The predictor's current Adam ``state_dict`` (for a checkpoint)."""
        self._check_idle()
        return self._worker.call("state")

    def rng_state(self) -> torch.Tensor:
        """The worker process's torch generator state (for a checkpoint)."""
        self._check_idle()
        return torch.from_numpy(self._worker.call("rng_state"))

    def set_rng_state(self, state: torch.Tensor) -> None:
        """Set the worker process's torch generator state (``--resume``)."""
        self._check_idle()
        self._worker.call("set_rng_state", state.numpy().copy())

    def _check_idle(self) -> None:
        if self._pending:
            raise RuntimeError("the predictor subprocess is busy with an update")

    def close(self) -> None:
        """End the subprocess."""
        self._worker.close()
