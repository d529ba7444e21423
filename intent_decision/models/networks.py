"""Networks of the integrated framework: spectrum attention net, trajectory decoder, policy.

* :class:`SpectrumAttentionNet` (predictor, parameters ω of Algorithm 1): spectrogram
  ``X_s(m, ω)`` of each SV's history ``(K, F, Ω, M)`` -> intention tensor ``P (K, D)``.
  Every frequency component ω is one token, embedded linearly from its *trend over the
  M time frames* for all F features (real and imaginary part per frame and feature,
  ``F·M·2`` values, plus the per-frame validity of the history), plus a learned
  frequency embedding. Multi-head attention runs across the Ω frequency tokens:
  ``softmax(Q Kᵀ / sqrt(d_k)) V`` per head with ``Q, K, V ∈ R^{Ω × d_k}``, the softmax
  taken over the frequency dimension (paper eq. 7), so the attention matrix relates
  the frequency components (LTO ~ low, STD ~ high) to each other. The heads are
  concatenated and linearly combined (plus a residual, layer norm and a small
  feed-forward block), then the intention decoder (MLP over the Ω tokens) produces
  ``P``. (Per-(f, ω) tokens with attention within each feature cost 6x more on CPU, so
  the F features share each frequency token.) Vehicles are independent rows of the
  batch: nothing mixes two vehicles, so a missing vehicle cannot change another one's
  intention; a vehicle with no observed sample gets ``P = 0``.
* :class:`TrajectoryDecoder` (training and display only): ``P`` -> future spectrogram
  ``(K, F, Ω, M)`` (real+imag, MLP) -> ISTFT -> normalised future trajectory
  ``(K, H, F)`` over ``[t+1, t+H]``; :func:`prediction_loss` is the paper's ``L_pred``.
* :class:`EgoAttentionNet` (actor θ and critic φ are two separate instances): the policy
  over the state matrix ``S_t`` ``(1+N, 7)`` and the *detached* intentions ``(N, D)`` of
  rows 1..N. A shared per-vehicle encoder (MLP over ``[s_i, P_i]``, ego row gets
  ``P = 0``) followed by ego-attention pooling (Leurent & Mercat 2019): the ego token
  queries all present vehicles (multi-head, masked by presence), the pooled vector is
  concatenated with the ego encoding and mapped to the head (5 logits or 1 value). This
  is permutation-invariant over SV rows and ignores padding rows exactly.
  ``use_intentions=False`` drops the intention input (the paper's PPO ablation) with the
  same code.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from intent_decision.features.spectral import (
    constant_velocity_future,
    history_spectrogram,
    istft_matrix,
    make_window,
    real_to_spectrogram,
)

# re-exported from their torch-free home
from intent_decision.models.config import N_ACTIONS as N_ACTIONS
from intent_decision.models.config import N_KIN as N_KIN
from intent_decision.models.config import N_PLAN as N_PLAN
from intent_decision.models.config import PREDICTIONS as PREDICTIONS
from intent_decision.models.config import STATE_DIM as STATE_DIM
from intent_decision.models.config import ModelConfig as ModelConfig
from intent_decision.models.config import with_plan as with_plan


class SpectrumAttentionNet(nn.Module):
    """Spectrogram of each SV's history -> intention tensor ``P (K, D)``."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        sc = config.spectral
        sc.validate()
        if config.d_model % config.n_heads:
            raise ValueError("d_model must be divisible by n_heads")
        self.config = config
        self.n_freq, self.n_frames = sc.n_freq, sc.n_frames
        d = config.d_model
        self.n_heads, self.d_k = config.n_heads, d // config.n_heads
        # token ω input: real+imag trend over the M frames of all F features + validity
        self.embed = nn.Linear(N_KIN * 2 * self.n_frames + self.n_frames, d)
        self.freq_emb = nn.Parameter(torch.zeros(1, self.n_freq, d))
        nn.init.normal_(self.freq_emb, std=0.02)
        self.L_q = nn.Linear(d, d)
        self.L_k = nn.Linear(d, d)
        self.L_v = nn.Linear(d, d)
        self.combine = nn.Linear(d, d)
        self.norm1 = nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))
        self.norm2 = nn.LayerNorm(d)
        self.intention_decoder = nn.Sequential(
            nn.Linear(self.n_freq * d, config.pred_hidden),
            nn.GELU(),
            nn.Linear(config.pred_hidden, config.intention_dim),
        )
        self.register_buffer("window", make_window(sc), persistent=False)
        # plain tuple (not registered: the state-dict keys stay the same) for fast access
        self._layers = (
            self.ffn[0],
            self.ffn[2],
            self.intention_decoder[0],
            self.intention_decoder[2],
        )

    def tokens_input(self, spec: torch.Tensor, frame_valid: torch.Tensor) -> torch.Tensor:
        """Parameter-free token layout ``(K, Ω, F·M·2 + M)``: token ω = trend of component ω
        over the frames of all features, plus the per-frame validity."""
        K = spec.shape[0]
        W, M = self.n_freq, self.n_frames
        trend = spec.permute(0, 2, 1, 3, 4).reshape(K, W, N_KIN * M * 2)
        fv = frame_valid.reshape(K, 1, M).expand(K, W, M)
        return torch.cat([trend, fv], dim=-1)

    def forward(self, spec: torch.Tensor, frame_valid: torch.Tensor) -> torch.Tensor:
        """:param spec: ``(K, F, Ω, M, 2)`` real spectrogram; :param frame_valid: ``(K, M)``.

        :return: ``P (K, D)``.
        """
        return self.forward_tokens(self.tokens_input(spec, frame_valid))

    def forward_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """``P (K, D)`` from :meth:`tokens_input` (precomputed once per rollout in training).

        Submodules are applied through their functional form (same ops as calling them,
        less per-call overhead at these small sizes).
        """
        K, W = tokens.shape[0], self.n_freq
        x = F.linear(tokens, self.embed.weight, self.embed.bias) + self.freq_emb  # (K, Ω, d)
        # multi-head attention across the frequency components, computed in a
        # "vehicles last" layout (Ω, h, d_k, K): with Ω = n_fft/2 + 1 tokens of d_k
        # values, batched matmuls and a softmax over a 5-long last dimension run at a few
        # elements per kernel step, while here every elementwise op and reduction
        # vectorises over the K vehicles (same arithmetic; a predictor training step at
        # K = 256 went from 8.0 to 6.3 ms)
        h, dk = self.n_heads, self.d_k
        w_qkv = torch.cat([self.L_q.weight, self.L_k.weight, self.L_v.weight])  # (3d, d)
        b_qkv = torch.cat([self.L_q.bias, self.L_k.bias, self.L_v.bias])
        x_t = x.permute(1, 2, 0).contiguous()  # (Ω, d, K)
        qkv = torch.baddbmm(b_qkv[:, None].expand(W, -1, K), w_qkv.expand(W, -1, -1), x_t)
        q, k, v = qkv.reshape(W, 3, h, dk, K).unbind(1)  # each (Ω, h, d_k, K)
        scores = (q.unsqueeze(1) * k.unsqueeze(0)).sum(3) / math.sqrt(dk)  # (Ω_q, Ω_k, h, K)
        attn = torch.softmax(scores, dim=1)  # over the frequency components (keys)
        heads = (attn.unsqueeze(3) * v.unsqueeze(0)).sum(1).reshape(W, h * dk, K)
        combined = torch.baddbmm(  # concatenated heads, linearly combined: (Ω, d, K)
            self.combine.bias[:, None].expand(W, -1, K),
            self.combine.weight.expand(W, -1, -1),
            heads,
        )
        n1, n2 = self.norm1, self.norm2
        ffn0, ffn2, dec0, dec2 = self._layers
        x = x + combined.permute(2, 0, 1)
        x = F.layer_norm(x, n1.normalized_shape, n1.weight, n1.bias, n1.eps)
        h = F.gelu(F.linear(x, ffn0.weight, ffn0.bias))
        x = x + F.linear(h, ffn2.weight, ffn2.bias)
        x = F.layer_norm(x, n2.normalized_shape, n2.weight, n2.bias, n2.eps)
        h = F.gelu(F.linear(x.reshape(K, -1), dec0.weight, dec0.bias))
        return F.linear(h, dec2.weight, dec2.bias)

    def from_history(
        self, hist: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(P (K, D), ref (K, 2))`` from raw world-frame histories ``(K, H, 6)``."""
        spec, fv, ref = history_spectrogram(hist, mask, self.config.spectral)
        if spec.shape[0] == 0:
            return spec.new_zeros(0, self.config.intention_dim), ref
        if not isinstance(mask, torch.Tensor):  # (a tensor stays a graph input when traced)
            mask = torch.from_numpy(np.ascontiguousarray(mask))
        valid = mask.to(torch.bool).any(dim=-1, keepdim=True)
        return self(spec, fv) * valid, ref


class TrajectoryDecoder(nn.Module):
    """``P (K, D)`` -> future spectrogram -> ISTFT -> normalised future ``(K, H, 6)``.

    With ``residual_cv`` the ISTFT output is a residual: :meth:`forward` adds it to the
    constant-velocity extrapolation of ``last``, the history's latest normalised sample
    (:func:`~intent_decision.features.spectral.constant_velocity_future`); without
    ``last`` it returns the residual alone, which training compares with the targets
    minus that same extrapolation (the same loss, no extra graph input).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        sc = config.spectral
        self.spectral = sc
        self.residual_cv = config.residual_cv
        self.shape = (N_KIN, sc.n_freq, sc.n_frames, 2)
        self.mlp = nn.Sequential(
            nn.Linear(config.intention_dim, config.pred_hidden),
            nn.GELU(),
            nn.Linear(config.pred_hidden, math.prod(self.shape)),
        )
        if self.residual_cv:  # start from constant velocity (zeroing draws no random numbers)
            nn.init.zeros_(self.mlp[2].weight)
            nn.init.zeros_(self.mlp[2].bias)
        self.register_buffer("window", make_window(sc), persistent=False)
        # ISTFT as a fixed (Ω·M·2, H) matrix (built from torch.istft, equal to float32
        # rounding); not persistent, so the checkpoint layout is unchanged
        self.register_buffer("istft_matrix", istft_matrix(sc).clone(), persistent=False)

    def spectrogram(self, intentions: torch.Tensor) -> torch.Tensor:
        """Predicted future spectrogram, complex ``(K, F, Ω, M)``."""
        return real_to_spectrogram(self.mlp(intentions).reshape(-1, *self.shape))

    def forward(self, intentions: torch.Tensor, last: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised future ``(K, H, 6)`` of intentions ``(K, D)``; with ``residual_cv``
        and ``last (K, 6)``, plus the constant-velocity extrapolation of ``last``."""
        out = self._decode(intentions)
        if self.residual_cv and last is not None:
            out = out + constant_velocity_future(last, self.spectral)
        return out

    def _decode(self, intentions: torch.Tensor) -> torch.Tensor:
        K = intentions.shape[0]
        if K == 0:
            return intentions.new_zeros(0, self.spectral.horizon, N_KIN)
        m = self.mlp
        B = self.istft_matrix  # (Q = Ω·M·2, H)
        h = F.gelu(F.linear(intentions, m[0].weight, m[0].bias))  # (K, hidden)
        if K * B.shape[0] <= h.shape[1] * B.shape[1] * 4:
            # few vehicles (inference): spectrogram, then ISTFT
            spec = F.linear(h, m[2].weight, m[2].bias).reshape(K, N_KIN, B.shape[0])
            return (spec @ B).transpose(-1, -2)  # == istft(spectrogram(P))
        # many vehicles (training): the last layer and the ISTFT are both linear, so
        # (h Wᵀ + b) B = h (Wᵀ B) + b B; composing them first costs F·Q·hidden·H once
        # instead of K·F·Q·(hidden + H) (same function and gradients, float32 rounding)
        hid = h.shape[1]
        w = m[2].weight.reshape(N_KIN, B.shape[0], hid).transpose(1, 2) @ B  # (F, hid, H)
        b = m[2].bias.reshape(N_KIN, B.shape[0]) @ B  # (F, H)
        out = h @ w.transpose(0, 1).reshape(hid, -1) + b.reshape(-1)  # (K, F·H)
        return out.reshape(K, N_KIN, -1).transpose(-1, -2)


def prediction_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Masked ``L_pred = 1/(H·F) Σ_τ ||ŝ_τ − s_τ||₂`` averaged over vehicles.

    :param pred: ``(K, H, F)`` predicted (normalised) future; :param target: same shape;
    :param mask: ``(K, H)`` bool, ``False`` where the target is missing (vehicle left,
        episode or rollout ended). Masked samples contribute nothing (their target values
        may be anything); the sum is divided by ``F ×`` the number of valid samples, which
        equals the paper's ``1/(H·F)`` when every target is present.
    """
    m = mask.to(pred.dtype)
    err = torch.sqrt(((pred - target) ** 2).sum(-1) + 1e-12)  # (K, H) Euclidean
    err = torch.where(mask, err, torch.zeros_like(err))
    return err.sum() / (m.sum().clamp(min=1.0) * pred.shape[-1])


class EgoAttentionNet(nn.Module):
    """Per-vehicle encoder + ego-attention pooling -> ``out_dim`` (logits or value)."""

    def __init__(self, config: ModelConfig, out_dim: int) -> None:
        super().__init__()
        self.takes_p = config.policy_takes_p
        self.intention_dim = config.intention_dim
        h = config.policy_hidden
        if h % config.policy_heads:
            raise ValueError("policy_hidden must be divisible by policy_heads")
        self.n_heads, self.d_k = config.policy_heads, h // config.policy_heads
        in_dim = STATE_DIM + (config.intention_dim if self.takes_p else 0)
        self.encoder = nn.Sequential(nn.Linear(in_dim, h), nn.Tanh(), nn.Linear(h, h), nn.Tanh())
        self.q = nn.Linear(h, h, bias=False)
        self.k = nn.Linear(h, h, bias=False)
        self.v = nn.Linear(h, h, bias=False)
        self.combine = nn.Linear(h, h)
        self.head = nn.Sequential(nn.Linear(2 * h, h), nn.Tanh(), nn.Linear(h, out_dim))
        # plain tuple (not registered: the state-dict keys stay the same) for fast access
        self._layers = (self.encoder[0], self.encoder[2], self.head[0], self.head[2])

    def prepare(
        self, state: torch.Tensor, intentions: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Parameter-free inputs ``(x (B, R, in_dim), key_mask (B, 1, R))`` of
        :meth:`forward_prepared`; the actor and critic share them."""
        B, R, _ = state.shape
        x = state
        if self.takes_p:
            if intentions is None:
                intentions = state.new_zeros(B, R - 1, self.intention_dim)
            if intentions.shape[1] == R - 1:  # the ego row gets P = 0
                pad = state.new_zeros(B, 1, self.intention_dim)
                intentions = torch.cat([pad, intentions], dim=1)
            x = torch.cat([state, intentions.detach()], dim=-1)
        absent = ~(state[..., 0] > 0.5)
        absent[:, 0] = False  # the ego always attends to itself
        return x, absent[:, None, :]

    def forward(self, state: torch.Tensor, intentions: torch.Tensor | None) -> torch.Tensor:
        """:param state: ``(B, 1+N, 7)``; :param intentions: ``(B, N, D)`` (detached) or
        None; ``(B, 1+N, D)``: the ego row's own input in front (:func:`with_plan`)."""
        return self.forward_prepared(*self.prepare(state, intentions))

    def forward_prepared(self, x: torch.Tensor, absent: torch.Tensor) -> torch.Tensor:
        B, R, _ = x.shape
        enc0, enc2, head0, head2 = self._layers
        e = torch.tanh(F.linear(x, enc0.weight, enc0.bias))
        e = torch.tanh(F.linear(e, enc2.weight, enc2.bias))  # (B, R, h)
        # one query (the ego) per head: dot products and the weighted sum as broadcast
        # multiply-and-sum, which beats batched (1 × d_k) @ (d_k × R) matmuls at this size
        q = F.linear(e[:, 0], self.q.weight).reshape(B, self.n_heads, 1, self.d_k)
        k = F.linear(e, self.k.weight).reshape(B, R, self.n_heads, self.d_k).transpose(1, 2)
        v = F.linear(e, self.v.weight).reshape(B, R, self.n_heads, self.d_k).transpose(1, 2)
        scores = (q * k).sum(-1) / math.sqrt(self.d_k)  # (B, h, R)
        scores = scores.masked_fill(absent, -1e9)
        pooled = (torch.softmax(scores, dim=-1).unsqueeze(-1) * v).sum(-2).reshape(B, -1)
        pooled = F.linear(pooled, self.combine.weight, self.combine.bias)
        h = torch.tanh(F.linear(torch.cat([e[:, 0], pooled], dim=-1), head0.weight, head0.bias))
        return F.linear(h, head2.weight, head2.bias)


class IntentModel(nn.Module):
    """All trainable parts: predictor (ω), decoder, actor (θ), critic (φ)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.predictor = SpectrumAttentionNet(config)
        self.decoder = TrajectoryDecoder(config)
        self.actor = EgoAttentionNet(config, N_ACTIONS)
        self.critic = EgoAttentionNet(config, 1)

    def predictor_parameters(self) -> list[nn.Parameter]:
        return [*self.predictor.parameters(), *self.decoder.parameters()]

    def logits(self, state: torch.Tensor, intentions: torch.Tensor | None) -> torch.Tensor:
        return self.actor(state, intentions)

    def value(self, state: torch.Tensor, intentions: torch.Tensor | None) -> torch.Tensor:
        return self.critic(state, intentions).squeeze(-1)

    def logits_and_value(
        self, state: torch.Tensor, intentions: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits (B, 5), value (B,))``; the parameter-free input preparation is shared."""
        prepared = self.actor.prepare(state, intentions)
        return self.actor.forward_prepared(*prepared), self.critic.forward_prepared(
            *prepared
        ).squeeze(-1)
