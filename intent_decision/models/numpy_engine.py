"""The inference paths of :class:`~.networks.IntentModel` in numpy, with fused weights.

At 8 SVs a decision is about a hundred tiny tensor operations, and their cost is the
per-operation overhead, not the arithmetic: inside the traced TorchScript graphs
(:class:`~.traced.TracedGraphs`) an ATen call costs ~1.5 µs even for an add, a numpy
elementwise op on arrays this small ~0.6 µs (``python bench/bench_ops.py``).
:class:`NumpyEngine` computes the same functions as the traced inference graphs from
a *snapshot* of the model's weights, with every linear map that does not depend on the
input composed ahead of time:

* **STFT + token embedding.** The centred STFT of the normalised history, the token
  layout (each frequency component's trend over the time frames of all features), the
  frame validity and the linear token embedding are all linear in the history and its
  mask, so they collapse into two matrices: ``(H·6) -> (Ω·d)`` for the samples (with the
  position and velocity scales folded in) and ``H -> (Ω·d)`` for the mask; the bias and
  the learned frequency embedding add up to one ``(Ω·d)`` constant.
* **Attention scaling.** ``1/sqrt(d_k)`` is folded into the query weights (predictor and
  policy).
* **Ego attention's output.** The policy's head-combining linear layer and the first
  layer of its output head are composed into one matrix on the pooled vector.
* **Trajectory decoder.** Its last linear layer, the ISTFT (a fixed matrix) and the
  de-normalisation of ``x, y`` compose into one ``hidden -> (2·H)`` matrix (a
  ``residual_cv`` decoder adds the constant-velocity extrapolation of the latest
  gap-filled sample, in metres).

Everything else (gap filling, softmax, layer norm, exact erf GELU, tanh) is the same
arithmetic as the torch modules, in float32. The token-wise maps run on one
``(K·Ω, d)`` matrix (one matrix product each, not one per SV), scalars are Python floats
(numpy keeps float32 without converting a scalar each time) and the layer norm's
averaging vectors are made once. The results agree with the traced graphs
to float32 rounding (about 1e-6 relative; tests check intentions, logits and decoded
trajectories to 1e-5 and the chosen maneuvers exactly), not bit for bit: the order of
the summations differs. Within the engine, the same inputs give the same outputs bit
for bit, in any process.

The snapshot is refreshed automatically when any of the model's parameters changes in
place (``load_state_dict``, an optimizer step): every call compares the parameters'
version counters with the ones it was built from, so the engine cannot silently run
stale weights.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import erf

from intent_decision.features.spectral_config import HVX, HX, HY, SpectralConfig
from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.vehicle_table import PRESENCE
from intent_decision.models.config import N_KIN, ModelConfig

if TYPE_CHECKING:
    from intent_decision.models.networks import IntentModel

_F32 = np.float32
_SQRT_HALF = 1.0 / math.sqrt(2.0)
_MEANS: dict[int, np.ndarray] = {}  # width -> its (width, 1) averaging vector
_VERSION = operator.attrgetter("_version")


def gelu(x: np.ndarray) -> np.ndarray:
    """Exact (erf) GELU, as ``torch.nn.functional.gelu``'s default."""
    return 0.5 * x * (1.0 + erf(x * _SQRT_HALF))


def _mean_last(x: np.ndarray) -> np.ndarray:
    # a matmul with a constant vector: ~0.7 µs, against ~3.4 µs for ``mean`` at these
    # sizes (bench/bench_ops.py); the vector is made once per width
    n = x.shape[-1]
    ones = _MEANS.get(n)
    if ones is None:
        ones = _MEANS[n] = np.full((n, 1), 1.0 / n, dtype=_F32)
    return x @ ones


def layer_norm(x: np.ndarray, weight: np.ndarray, bias: np.ndarray, eps: float) -> np.ndarray:
    """Layer norm over the last axis (biased variance, as torch)."""
    xc = x - _mean_last(x)
    return xc / np.sqrt(_mean_last(xc * xc) + float(eps)) * weight + bias


def softmax(x: np.ndarray, axis: int) -> np.ndarray:
    """Softmax along ``axis``, shifted by the global maximum (one reduction instead of
    one per row: the same function, as the shift cancels). A row whose entries all lie
    far below the global maximum would lose precision in float32's subnormal range
    (or underflow to 0/0), so when any row sums to less than 1e-30 the per-row maximum
    is used instead (1e-30 keeps a row's largest term a normal float; the terms it
    flushes are below 1e-7 of it, as in the per-row form)."""
    e = np.exp(x - x.max())
    total = e.sum(axis, keepdims=True)
    if total.min() < 1e-30:
        e = np.exp(x - x.max(axis, keepdims=True))
        total = e.sum(axis, keepdims=True)
    return e / total


def fill_history(
    hist: np.ndarray, mask: np.ndarray, config: SpectralConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gap-filled history relative to its reference position, *before* scaling.

    The numpy form of :func:`~intent_decision.features.spectral.normalize_history`
    without its division by the scales (the engine folds those into its weights):

    :param hist: ``(K, H, 6)`` float32 world-frame samples, oldest first.
    :param mask: ``(K, H)`` bool, ``True`` where observed.
    :return: ``(u (K, H, 6), ref (K, 2), valid (K,))``: positions minus ``ref`` (the
        latest valid position), velocities and sin/cos, every missing sample filled by
        constant velocity from the nearest valid one; ``ref = 0`` for a vehicle with no
        valid sample, whose ``u`` is meaningless (its intention is zeroed).
    """
    K, H, _ = hist.shape
    if mask.all():  # every sample observed (the common case): nothing to fill
        ref = hist[:, -1, HX : HY + 1].copy()
        u = hist.copy()
        u[..., HX : HY + 1] -= ref[:, None, :]
        return u, ref, np.ones(K, dtype=bool)
    t = np.arange(H)
    valid = mask.any(-1)
    idx_before = np.maximum.accumulate(np.where(mask, t, -1), axis=-1)
    last = idx_before[:, -1].clip(0, H - 1)
    ref = hist[np.arange(K), last, HX : HY + 1] * valid[:, None]
    first = np.where(mask, t, H).min(-1, keepdims=True)
    src = np.where(idx_before >= 0, idx_before, first).clip(0, H - 1)
    gathered = np.take_along_axis(hist, src[..., None], axis=1)
    steps = (t - src).astype(_F32)[..., None] * _F32(config.dt)
    m = mask[..., None]
    u = np.where(m, hist, gathered)
    filled_pos = gathered[..., HX : HY + 1] + gathered[..., HVX : HVX + 2] * steps
    u[..., HX : HY + 1] = np.where(m, hist[..., HX : HY + 1], filled_pos) - ref[:, None, :]
    return u, ref, valid


class _Policy:
    """Fused weights of one :class:`~.networks.EgoAttentionNet` (actor or critic): the
    arrays of :func:`~.fusion.fuse` under ``prefix``."""

    def __init__(self, w: Mapping[str, np.ndarray], prefix: str, n_heads: int) -> None:
        for name in ("w0", "b0", "w1", "b1", "wq", "wkv", "wa", "wpool", "bh", "w2", "b2"):
            setattr(self, name, w[prefix + name])
        self.takes_p = bool(w[prefix + "takes_p"])
        self.n_heads = int(n_heads)
        self.d_k = self.wq.shape[1] // self.n_heads

    def __call__(self, state: np.ndarray, intentions: np.ndarray | None) -> np.ndarray:
        """``(B, 1+N, 7)`` states and ``(B, N, D)`` intentions (or ``(B, 1+N, D)``, the
        ego's row in front) -> outputs ``(B, out)``."""
        B, R, _ = state.shape
        x = state
        if self.takes_p:
            d = self.w0.shape[0] - state.shape[-1]
            x = np.zeros((B, R, self.w0.shape[0]), dtype=_F32)
            x[..., : state.shape[-1]] = state
            if intentions is not None:  # (B, N, D), or (B, 1+N, D) with the ego's row
                x[:, R - intentions.shape[1] :, state.shape[-1] : state.shape[-1] + d] = intentions
        e = np.tanh(x @ self.w0 + self.b0)
        e = np.tanh(e @ self.w1 + self.b1)  # (B, R, h)
        nh, dk = self.n_heads, self.d_k
        q = (e[:, 0] @ self.wq).reshape(B, 1, nh, dk)
        kv = e @ self.wkv  # (B, R, 2h)
        k = kv[..., : nh * dk].reshape(B, R, nh, dk)
        v = kv[..., nh * dk :].reshape(B, R, nh, dk)
        scores = (q * k).sum(-1)  # (B, R, heads)
        absent = ~(state[..., 0] > 0.5)
        absent[:, 0] = False  # the ego always attends to itself
        scores = np.where(absent[..., None], _F32(-1e9), scores)
        pooled = (softmax(scores, axis=1)[..., None] * v).sum(1).reshape(B, nh * dk)
        hid = np.tanh(e[:, 0] @ self.wa + pooled @ self.wpool + self.bh)
        return hid @ self.w2 + self.b2


class NumpyEngine:
    """Predictor, trajectory decoder and actor as fused numpy computations.

    The inference subset of :class:`~.traced.TracedGraphs`, on numpy arrays: every
    method takes and returns float32 arrays (no torch on the decision path, none
    imported: the inference runtime builds the engine from a weight file,
    :mod:`~.runtime`).

    :param weights: the fused arrays (:func:`~.fusion.fuse`, or a runtime weight file).
    :param config: the model's config.
    """

    def __init__(self, weights: Mapping[str, np.ndarray], config: ModelConfig) -> None:
        self.config = config
        self._model: IntentModel | None = None
        self._versions: tuple[int, ...] = ()
        self.load(weights)

    @classmethod
    def from_model(cls, model: IntentModel) -> NumpyEngine:
        """The engine of ``model``'s current weights, re-fused whenever they change in
        place (``load_state_dict``, an optimizer step: every call compares the
        parameters' version counters with the ones it was fused from)."""
        from intent_decision.models.fusion import fuse

        engine = cls(fuse(model), model.config)
        engine._model = model
        engine._versions = engine._param_versions()
        return engine

    def load(self, weights: Mapping[str, np.ndarray]) -> None:
        """Use ``weights`` (the arrays of :func:`~.fusion.fuse`) from now on."""
        cfg = self.config
        w = {k: np.asarray(v) for k, v in weights.items()}
        for name in (
            "w_samples", "w_mask", "tok_bias", "w_qkv", "b_qkv", "w_comb", "b_comb",
            "w_f0", "b_f0", "w_f1", "b_f1", "w_d0", "b_d0", "w_d1", "b_d1",
            "w_t0", "b_t0", "w_xy", "b_xy", "cv_steps",
        ):  # fmt: skip
            setattr(self, name, w[name])
        self.ln1 = (w["ln1.weight"], w["ln1.bias"], float(w["ln1.eps"]))
        self.ln2 = (w["ln2.weight"], w["ln2.bias"], float(w["ln2.eps"]))
        self.n_heads, self.n_freq, self.d_model = cfg.n_heads, cfg.spectral.n_freq, cfg.d_model
        self.d_k = cfg.d_model // cfg.n_heads
        self.residual_cv = cfg.residual_cv
        self.actor_net = _Policy(w, "actor.", cfg.policy_heads)
        self.intention_dim, self.horizon, self.n_svs = cfg.intention_dim, cfg.horizon, cfg.n_svs
        self.use_intentions = cfg.use_intentions

    def refresh(self) -> None:
        """Re-fuse the weights of the model the engine was made from (``from_model``)."""
        if self._model is not None:
            from intent_decision.models.fusion import fuse

            self.load(fuse(self._model))
            self._versions = self._param_versions()

    def _param_versions(self) -> tuple[int, ...]:
        return tuple(map(_VERSION, self._model.parameters())) if self._model else ()

    def _check_fresh(self) -> None:
        if self._model is not None and self._param_versions() != self._versions:
            self.refresh()

    # ------------------------------------------------------------------ predictor
    def _intentions(self, u: np.ndarray, mask: np.ndarray, valid: np.ndarray) -> np.ndarray:
        K, W, d, nh, dk = u.shape[0], self.n_freq, self.d_model, self.n_heads, self.d_k
        x = u.reshape(K, -1) @ self.w_samples + mask.astype(_F32) @ self.w_mask
        x = (x + self.tok_bias).reshape(K * W, d)  # every SV's tokens, one per row
        qkv = (x @ self.w_qkv + self.b_qkv).reshape(K, W, 3, nh, dk).transpose(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]  # (K, heads, Ω, d_k)
        attn = softmax(q @ k.transpose(0, 1, 3, 2), axis=-1)  # over the frequency keys
        heads = (attn @ v).transpose(0, 2, 1, 3).reshape(K * W, d)
        x = layer_norm(x + heads @ self.w_comb + self.b_comb, *self.ln1)
        x = x + gelu(x @ self.w_f0 + self.b_f0) @ self.w_f1 + self.b_f1
        x = layer_norm(x, *self.ln2)
        p = gelu(x.reshape(K, W * d) @ self.w_d0 + self.b_d0) @ self.w_d1 + self.b_d1
        return np.where(valid[:, None], p, _F32(0.0))

    def _predict(
        self, hist: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._check_fresh()
        K, H = hist.shape[:2]
        if K == 0:
            empty = np.zeros((0, self.intention_dim), _F32)
            return empty, np.zeros((0, 2), _F32), np.zeros((0, H, N_KIN), _F32)
        u, ref, valid = fill_history(hist, mask, self.config.spectral)
        return self._intentions(u, mask, valid), ref, u

    def predictor(self, hist: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(P (K, D), ref (K, 2))`` of histories ``(K, H, 6)`` with masks ``(K, H)``."""
        return self._predict(hist, mask)[:2]

    def predict_and_decode(
        self, hist: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(P (K, D), ref (K, 2), xy (K, H, 2))``: :meth:`predictor` and the predicted
        world-frame future ``x, y`` over ``[t+1, t+H]``."""
        p, ref, u = self._predict(hist, mask)
        return p, ref, self._decode_xy(p, ref, u)

    def _decode_xy(self, p: np.ndarray, ref: np.ndarray, u: np.ndarray) -> np.ndarray:
        hid = gelu(p @ self.w_t0 + self.b_t0)
        xy = (hid @ self.w_xy + self.b_xy).reshape(p.shape[0], 2, self.horizon).transpose(0, 2, 1)
        if self.residual_cv:  # plus constant velocity from the latest (filled) sample
            last = u[:, -1]
            xy = xy + (last[:, None, HX : HY + 1] + last[:, None, HVX : HVX + 2] * self.cv_steps)
        return xy + ref[:, None, :]

    # -------------------------------------------------------------------- planner
    def actor(self, state: np.ndarray, p: np.ndarray | None) -> np.ndarray:
        """Maneuver logits ``(B, 5)`` of states ``(B, 1+N, 7)`` and intentions ``(B, N, D)``."""
        self._check_fresh()
        return self.actor_net(state, p)

    def decide(
        self,
        hist: np.ndarray,
        mask: np.ndarray,
        table: np.ndarray,
        state_matrix_config: StateMatrixConfig,
        decode: bool = False,
    ) -> tuple[np.ndarray, ...]:
        """``(P (N, D), logits (1, 5))`` of one ego's SV histories and vehicle table
        ``(1+N, 8)`` (its state matrix normalised by ``state_matrix_config``), plus the
        decoded ``x, y`` ``(N, H, 2)`` with ``decode``: the same functions as the traced
        ``decide`` / ``decide_and_decode`` graphs."""
        p, ref, u = self._predict(hist, mask)
        state = state_matrix(table, state_matrix_config)[None]
        p_in = None
        if self.use_intentions:
            p_in = np.where(table[1:, PRESENCE : PRESENCE + 1] > 0.5, p, _F32(0.0))[None]
        logits = self.actor_net(state, p_in)
        if decode:
            return p, logits, self._decode_xy(p, ref, u)
        return p, logits
