"""TorchScript traces of the inference paths, for a fixed number of rows.

At 8 SVs every network here is a few dozen tiny ops, so a decision costs far more in
Python dispatch than in arithmetic. :class:`TracedGraphs` records each inference path
once with :func:`torch.jit.trace` and then runs the recorded graph:

* ``predictor(hist (K, H, 6), mask (K, H)) -> (P (K, D), ref (K, 2))``: normalisation,
  STFT, spectrum attention net and the no-history masking (:meth:`SpectrumAttentionNet.\
from_history`);
* ``decoder(P (K, D), ref (K, 2), last (K, 6)) -> (K, H, 2)``: trajectory decoder +
  ISTFT, world frame (display and the ``decode_at_inference`` benchmark only; ``last``,
  the latest normalised history sample, is used by ``residual_cv`` decoders only);
* ``decide(hist (N, H, 6), mask (N, H), table (1+N, 8)) -> (P (N, D), logits (1, 5))``:
  state matrix, predictor and actor in one graph (one decision of
  :class:`~intent_decision.planning.pipeline.DecisionPipeline`; the same ops as
  ``predictor`` followed by ``actor``, so the same numbers), and
  ``decide_and_decode`` which also returns the decoded trajectories;
* ``actor(state (B, 1+N, 7), P (B, N, D)) -> logits (B, 5)`` and
  ``actor_critic(...) -> (logits, value (B,))``;
* ``act(hist (B·N, H, 6), mask (B·N, H), state (B, 1+N, 7), u (B,)) -> (P, action,
  log-probability)``: predictor, actor and the sampling of an action (by the inverse CDF
  at the uniform ``u``) for B envs in one graph (a step of rollout collection).

:class:`PredictionLossGraph` does the same for the predictor's training loss ``L_pred``
(differentiable). A traced loss must be checked over several calls: TorchScript
optimises the graph after its first runs, and for joint PPO's policy loss that optimised
backward was wrong, so that one runs eagerly.

The traces are *not* frozen: they hold the model's own parameter tensors, so an in-place
weight update (``load_state_dict``, an optimizer step) is seen by the next call without
re-tracing. A graph is specialised to the row counts it was traced with; a call with
other shapes goes through the eager module instead (same math, same weights).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch
from torch import nn

from intent_decision.features.spectral import denormalize_future, normalize_history
from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix_torch
from intent_decision.features.vehicle_table import N_COLUMNS, PRESENCE
from intent_decision.models.networks import (
    STATE_DIM,
    IntentModel,
    TrajectoryDecoder,
    prediction_loss,
)


class _Predictor(nn.Module):
    def __init__(self, model: IntentModel) -> None:
        super().__init__()
        self.predictor = model.predictor

    def forward(self, hist: torch.Tensor, mask: torch.Tensor):
        return self.predictor.from_history(hist, mask)


class _Decoder(nn.Module):
    def __init__(self, model: IntentModel) -> None:
        super().__init__()
        self.decoder = model.decoder
        self.spectral = model.config.spectral

    def forward(self, p: torch.Tensor, ref: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
        return denormalize_future(self.decoder(p, last), ref, self.spectral)[..., :2]


class _Actor(nn.Module):
    def __init__(self, model: IntentModel) -> None:
        super().__init__()
        self.actor = model.actor

    def forward(self, state: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return self.actor(state, p)


class _ActorCritic(nn.Module):
    def __init__(self, model: IntentModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, state: torch.Tensor, p: torch.Tensor):
        return self.model.logits_and_value(state, p)


class _Decide(nn.Module):
    def __init__(
        self, model: IntentModel, state_matrix: StateMatrixConfig, decode: bool = False
    ) -> None:
        super().__init__()
        self.predictor = model.predictor
        self.actor = model.actor
        self.state_matrix = state_matrix
        self.decode = _Decoder(model) if decode else None

    def forward(self, hist: torch.Tensor, mask: torch.Tensor, table: torch.Tensor):
        p, ref = self.predictor.from_history(hist, mask)
        state = state_matrix_torch(table, self.state_matrix)[None]
        present = table[1:, PRESENCE : PRESENCE + 1] > 0.5  # padding rows get P = 0
        logits = self.actor(state, torch.where(present, p, 0.0)[None])
        if self.decode is None:
            return p, logits
        return p, logits, self.decode(p, ref, latest_sample(self.decode.decoder, hist, mask))


def latest_sample(
    decoder: TrajectoryDecoder, hist: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """The decoder's ``last`` input: the latest normalised (gap-filled) history sample
    ``(K, 6)`` for a ``residual_cv`` decoder, zeros (unused) otherwise."""
    if decoder.residual_cv:
        return normalize_history(hist, mask, decoder.spectral)[0][:, -1]
    return hist.new_zeros(hist.shape[0], hist.shape[-1])


class _Act(nn.Module):
    def __init__(self, model: IntentModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, hist: torch.Tensor, mask: torch.Tensor, state: torch.Tensor, u: torch.Tensor):
        batch, n_svs = state.shape[0], state.shape[1] - 1
        if self.model.config.use_intentions:
            p, _ = self.model.predictor.from_history(hist, mask)
        else:
            p = hist.new_zeros(hist.shape[0], self.model.config.intention_dim)
        logits = self.model.actor(state, p.reshape(batch, n_svs, -1))
        return (p, *sample_maneuver(logits, u))


def sample_maneuver(logits: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(action (B,), log π(action) (B,))`` drawn from the logits ``(B, 5)`` by the
    inverse CDF at ``u ~ U(0, 1)`` ``(B,)``: the first action whose cumulative probability
    reaches ``u``."""
    logp_all = torch.log_softmax(logits, dim=-1)
    cdf = torch.cumsum(logp_all.exp(), dim=-1)
    action = (cdf < u[:, None]).sum(-1).clamp(max=logits.shape[-1] - 1)
    return action, logp_all.gather(1, action[:, None])[:, 0]


class _PredictionLoss(nn.Module):
    def __init__(self, model: IntentModel) -> None:
        super().__init__()
        self.predictor, self.decoder = model.predictor, model.decoder

    def forward(self, tokens: torch.Tensor, target: torch.Tensor, mask: torch.Tensor):
        return prediction_loss(self.decoder(self.predictor.forward_tokens(tokens)), target, mask)


class PredictionLossGraph:
    """``L_pred`` of precomputed predictor tokens ``(K, Ω, ·)`` against normalised targets
    ``(K, H, 6)`` with masks ``(K, H)``: the predictor's training step in joint PPO.

    Traced (on first use) for ``rows`` vehicles per call; other row counts run the module
    eagerly (same math, same parameters). The trace runs as one graph call and its
    backward in the autograd engine, so a step costs a few calls instead of a few hundred
    op dispatches.
    """

    def __init__(self, model: IntentModel, rows: int) -> None:
        self.module, self.rows = _PredictionLoss(model), int(rows)
        self._graph: Callable | None = None

    def __call__(self, tokens: torch.Tensor, target: torch.Tensor, mask: torch.Tensor):
        if tokens.shape[0] != self.rows:
            return self.module(tokens, target, mask)
        if self._graph is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                self._graph = torch.jit.trace(
                    self.module, (tokens, target, mask), check_trace=False
                )
        return self._graph(tokens, target, mask)


def _trace(module: nn.Module, example: tuple[torch.Tensor, ...]) -> Callable:
    training = module.training
    try:
        with warnings.catch_warnings(), torch.no_grad():
            # one eager call first fills the feature caches (STFT/ISTFT matrices, window,
            # index ranges), so the trace holds them as constants instead of recording
            # their construction (an FFT of an identity basis) into every call
            module.eval()(*example)
            # shape-dependent Python branches (empty batches) are constant at a fixed shape
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            return torch.jit.trace(module.eval(), example, check_trace=False)
    finally:
        module.train(training)


class TracedGraphs:
    """Traced inference graphs of ``model`` for ``rows`` SVs per call and ``batch`` states.

    Each graph is traced on first use (a few hundred ms) or ahead of time with
    :meth:`prepare` (the ROS nodes do it in ``on_configure``, so no message waits for it).

    :param model: the model whose parameters the graphs use (shared, not copied).
    :param rows: K, histories per predictor call (N for one ego, ``E·N`` for E envs).
    :param batch: B, state matrices per actor call.
    :param state_matrix: the scenario's state-matrix normalisation (the ``decide``
        graphs compute the state matrix from the vehicle table).
    """

    NAMES: tuple[str, ...] = (
        "predictor",
        "decoder",
        "actor",
        "actor_critic",
        "decide",
        "decide_and_decode",
        "act",
    )

    def __init__(
        self,
        model: IntentModel,
        rows: int,
        batch: int = 1,
        state_matrix: StateMatrixConfig | None = None,
    ) -> None:
        self.model, self.rows, self.batch = model, int(rows), int(batch)
        self.state_matrix = state_matrix
        self._graphs: dict[str, Callable] = {}
        self._eager: dict[str, nn.Module] = {}

    def _examples(self, name: str) -> tuple[Callable[[], nn.Module], tuple[torch.Tensor, ...]]:
        if name.startswith("decide") and self.state_matrix is None:
            raise ValueError("the decide graphs need the scenario's state_matrix config")
        cfg = self.model.config
        H, N, D = cfg.horizon, cfg.n_svs, cfg.intention_dim
        hist = torch.zeros(self.rows, H, 6)
        hist[..., 5] = 1.0
        mask = torch.ones(self.rows, H, dtype=torch.bool)
        p = torch.zeros(self.batch, N, D)
        state = torch.zeros(self.batch, 1 + N, STATE_DIM)
        state[..., 0] = 1.0
        table = torch.zeros(1 + N, N_COLUMNS)
        table[:, PRESENCE] = 1.0
        table[:, -1] = 1.0  # cos ψ
        m = self.model
        return {
            "predictor": (lambda: _Predictor(m), (hist, mask)),
            "decoder": (
                lambda: _Decoder(m),
                (torch.zeros(self.rows, D), torch.zeros(self.rows, 2), torch.zeros(self.rows, 6)),
            ),
            "actor": (lambda: _Actor(m), (state, p)),
            "actor_critic": (lambda: _ActorCritic(m), (state, p)),
            "decide": (lambda: _Decide(m, self.state_matrix), (hist, mask, table)),
            "decide_and_decode": (
                lambda: _Decide(m, self.state_matrix, decode=True),
                (hist, mask, table),
            ),
            "act": (lambda: _Act(m), (hist, mask, state, torch.full((self.batch,), 0.5))),
        }[name]

    def _graph(self, name: str) -> Callable:
        graph = self._graphs.get(name)
        if graph is None:
            make, example = self._examples(name)
            graph = self._graphs[name] = _trace(make(), example)
        return graph

    def _run(self, name: str, traced_shape: bool, *args: torch.Tensor):
        """The traced graph ``name`` if the inputs have its shapes, else the same module
        run eagerly (same math, same weights)."""
        if traced_shape:
            return self._graph(name)(*args)
        module = self._eager.get(name)
        if module is None:
            module = self._eager[name] = self._examples(name)[0]()
        return module(*args)

    def prepare(self, *names: str) -> None:
        """Trace the named graphs now (all of :attr:`NAMES` without arguments; the
        ``decide`` graphs need ``state_matrix``)."""
        for name in names or self.NAMES:
            if name not in self.NAMES:
                raise ValueError(f"unknown graph {name!r}; valid: {', '.join(self.NAMES)}")
            self._graph(name)

    def _one_ego(self, hist: torch.Tensor) -> bool:
        return self.batch == 1 and hist.shape[0] == self.rows == self.model.config.n_svs

    def _batch(self, state: torch.Tensor, p: torch.Tensor) -> bool:
        # (intentions with the ego's row in front run eagerly)
        n = self.model.config.n_svs
        return state.shape[0] == p.shape[0] == self.batch and p.shape[1] == n

    def predictor(
        self, hist: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(P (K, D), ref (K, 2))`` of histories ``(K, H, 6)`` with masks ``(K, H)``."""
        return self._run("predictor", hist.shape[0] == self.rows, hist, mask)

    def decide(
        self, hist: torch.Tensor, mask: torch.Tensor, table: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(P (N, D), logits (1, 5))`` of one ego's SV histories and vehicle table
        ``(1+N, 8)`` (its state matrix is computed in the graph, with ``state_matrix``)."""
        return self._run("decide", self._one_ego(hist), hist, mask, table)

    def decide_and_decode(
        self, hist: torch.Tensor, mask: torch.Tensor, table: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`decide` plus the decoded future ``x, y`` ``(N, H, 2)`` of every row."""
        return self._run("decide_and_decode", self._one_ego(hist), hist, mask, table)

    def decode_xy(self, p: torch.Tensor, ref: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
        """Predicted world-frame future ``x, y`` ``(K, H, 2)`` (``last``: see
        :func:`latest_sample`)."""
        return self._run("decoder", p.shape[0] == self.rows, p, ref, last)

    def act(
        self, hist: torch.Tensor, mask: torch.Tensor, state: torch.Tensor, u: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(P (B·N, D), action (B,), log π(action) (B,))`` of B egos' SV histories
        ``(B·N, H, 6)``, masks and state matrices ``(B, 1+N, 7)``, the action drawn from
        π by the inverse CDF at ``u ~ U(0, 1)`` ``(B,)``: predictor, actor and sampling in
        one call (a rollout step of B envs; ``P = 0`` without intentions)."""
        traced = hist.shape[0] == self.rows and state.shape[0] == self.batch
        return self._run("act", traced, hist, mask, state, u)

    def actor(self, state: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """Maneuver logits ``(B, 5)``."""
        return self._run("actor", self._batch(state, p), state, p)

    def actor_critic(
        self, state: torch.Tensor, p: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits (B, 5), value (B,))``."""
        return self._run("actor_critic", self._batch(state, p), state, p)
