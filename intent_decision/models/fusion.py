"""The numpy engine's fused weights from a torch :class:`~.networks.IntentModel`.

:func:`fuse` composes every linear map of the inference paths that does not depend on the
input (see :mod:`~.numpy_engine`) and returns the arrays the engine runs, by name. It is
the only place that reads the torch model for the engine: the inference runtime stores
its output in a weight file (:mod:`~.runtime`) and needs no torch afterwards.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from intent_decision.features.spectral import (
    HVX,
    HX,
    HY,
    frame_validity_matrix,
    istft_matrix,
    stft_matrix,
)
from intent_decision.models.config import N_KIN
from intent_decision.models.networks import EgoAttentionNet, IntentModel

_F32 = np.float32


def _np(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().double().numpy())


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=_F32)


def _fuse_policy(net: EgoAttentionNet, prefix: str) -> dict[str, np.ndarray]:
    """One :class:`~.networks.EgoAttentionNet`'s fused arrays, named ``prefix + name``."""
    enc0, enc2, head0, head2 = net._layers
    h = _np(enc2.weight).shape[0]
    wh = _np(head0.weight)  # (h, 2h): [ego encoding | combined pooled vector]
    wa, wb = wh[:, :h], wh[:, h:]
    out = {
        "w0": _f32(_np(enc0.weight).T),
        "b0": _f32(_np(enc0.bias)),
        "w1": _f32(_np(enc2.weight).T),
        "b1": _f32(_np(enc2.bias)),
        "wq": _f32(_np(net.q.weight).T / math.sqrt(net.d_k)),
        "wkv": _f32(np.concatenate([_np(net.k.weight), _np(net.v.weight)]).T),
        "wa": _f32(wa.T),
        "wpool": _f32((wb @ _np(net.combine.weight)).T),  # combine, then head0
        "bh": _f32(_np(head0.bias) + wb @ _np(net.combine.bias)),
        "w2": _f32(_np(head2.weight).T),
        "b2": _f32(_np(head2.bias)),
        "takes_p": np.asarray(bool(net.takes_p)),
    }
    return {prefix + k: v for k, v in out.items()}


def fuse(model: IntentModel) -> dict[str, np.ndarray]:
    """The fused float32 arrays of ``model``'s current weights (predictor, trajectory
    decoder, actor), by the names :class:`~.numpy_engine.NumpyEngine` reads."""
    m, cfg = model, model.config
    sc = cfg.spectral
    H, W, M, d = sc.horizon, sc.n_freq, sc.n_frames, cfg.d_model
    pred = m.predictor
    w: dict[str, np.ndarray] = {}
    # STFT -> token layout -> embedding, as one (H·6, Ω·d) matrix on the samples
    a = _np(stft_matrix(sc)).reshape(H, W, M, 2)
    we = _np(pred.embed.weight)  # (d, 6·M·2 + M)
    we_spec = we[:, : N_KIN * M * 2].reshape(d, N_KIN, M, 2)
    w_samples = np.einsum("hwmc,jfmc->hfwj", a, we_spec)
    scale = np.ones(N_KIN)
    scale[HX : HY + 1] = 1.0 / sc.position_scale
    scale[HVX : HVX + 2] = 1.0 / sc.velocity_scale
    w_samples = w_samples * scale[None, :, None, None]
    w["w_samples"] = _f32(w_samples.reshape(H * N_KIN, W * d))
    fv = _np(frame_validity_matrix(sc))  # (H, M)
    w_mask = fv @ we[:, N_KIN * M * 2 :].T  # (H, d), the same for every token
    w["w_mask"] = _f32(np.tile(w_mask, (1, W)))
    tok_bias = _np(pred.embed.bias)[None] + _np(pred.freq_emb)[0]  # (Ω, d)
    w["tok_bias"] = _f32(tok_bias.reshape(W * d))
    # attention across the frequency tokens
    s = 1.0 / math.sqrt(pred.d_k)
    w_qkv = np.concatenate([_np(pred.L_q.weight) * s, _np(pred.L_k.weight), _np(pred.L_v.weight)])
    b_qkv = np.concatenate([_np(pred.L_q.bias) * s, _np(pred.L_k.bias), _np(pred.L_v.bias)])
    w["w_qkv"], w["b_qkv"] = _f32(w_qkv.T), _f32(b_qkv)
    w["w_comb"], w["b_comb"] = _f32(_np(pred.combine.weight).T), _f32(_np(pred.combine.bias))
    for name, norm in (("ln1", pred.norm1), ("ln2", pred.norm2)):
        w[f"{name}.weight"], w[f"{name}.bias"] = _f32(_np(norm.weight)), _f32(_np(norm.bias))
        w[f"{name}.eps"] = np.asarray(float(norm.eps))
    ffn0, ffn2, dec0, dec2 = pred._layers
    w["w_f0"], w["b_f0"] = _f32(_np(ffn0.weight).T), _f32(_np(ffn0.bias))
    w["w_f1"], w["b_f1"] = _f32(_np(ffn2.weight).T), _f32(_np(ffn2.bias))
    w["w_d0"], w["b_d0"] = _f32(_np(dec0.weight).T), _f32(_np(dec0.bias))
    w["w_d1"], w["b_d1"] = _f32(_np(dec2.weight).T), _f32(_np(dec2.bias))
    # trajectory decoder: last layer -> ISTFT -> de-normalised x, y as one matrix
    mlp = m.decoder.mlp
    w["w_t0"], w["b_t0"] = _f32(_np(mlp[0].weight).T), _f32(_np(mlp[0].bias))
    q = W * M * 2
    b_ist = _np(istft_matrix(sc))  # (Q, H)
    w2 = _np(mlp[2].weight).reshape(N_KIN, q, -1)[: HY + 1]  # x, y only: (2, Q, hid)
    b2 = _np(mlp[2].bias).reshape(N_KIN, q)[: HY + 1]
    w_xy = np.einsum("fqj,qh->jfh", w2, b_ist) * sc.position_scale  # (hid, 2, H)
    w["w_xy"] = _f32(w_xy.reshape(w_xy.shape[0], -1))
    w["b_xy"] = _f32((b2 @ b_ist).reshape(-1) * sc.position_scale)
    w["cv_steps"] = _f32((np.arange(1, H + 1) * sc.dt)[:, None])  # (H, 1) [s] ahead
    w.update(_fuse_policy(m.actor, "actor."))
    return w
