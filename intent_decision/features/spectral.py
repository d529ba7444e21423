"""Spectral features of a vehicle's segmented history: normalisation, STFT and ISTFT.

The spectrum attention net (paper Sec. III-A) sees each surrounding vehicle (SV) through
the short-time Fourier transform of its last ``H`` kinematic samples (trajectory buffer
``T_{ego,i}``, oldest first). This module holds the three deterministic steps around the
network:

1. :func:`normalize_history` — per-vehicle normalisation of a ``(K, H, 6)`` history
   ``[x, y, vx, vy, sin ψ, cos ψ]`` (world frame, from
   :meth:`~intent_decision.features.trajectory_buffer.TrajectoryBuffer.histories`):
   positions relative to the vehicle's *latest valid* position, divided by
   ``position_scale``; velocities divided by ``velocity_scale``; sin/cos unchanged.
   Missing samples (vehicle not observed yet / occluded: mask ``False``) are filled by
   **constant-velocity extrapolation** from the nearest valid sample (the last one before
   the gap, or for a short history the first valid one after it), so the signal stays
   smooth and the STFT sees no artificial step; the mask is returned with it and the
   network additionally gets a per-frame validity. A vehicle with no valid sample is all
   zeros.
2. :func:`stft` — ``torch.stft`` per feature (Hann window, ``n_fft`` 8, hop 2, centred,
   reflect padding) giving the spectrogram ``X_s(m, ω)`` of shape ``(K, F=6, Ω, M)``
   (complex), and :func:`spectrogram_to_real` / :func:`real_to_spectrogram` which store it
   as **real and imaginary parts** ``(K, F, Ω, M, 2)``. Real+imag rather than
   magnitude+phase because (a) the map to and from the time domain is then *linear*, so
   the trajectory decoder + ISTFT is a linear read-out whose prediction-loss gradients
   are well conditioned, (b) phase wraps at ±π and is undefined where the magnitude is
   ~0 (all the high-frequency bins of a smooth trajectory), which would make both the
   network input and the decoder target discontinuous, and (c) ISTFT of real+imag is an
   exact inverse without ``atan2``/``exp``.
3. :func:`istft` — the inverse (``torch.istft``, same window), used by the trajectory
   decoder to turn a predicted future spectrogram into a future trajectory over
   ``[t+1, t+H]``, and :func:`denormalize_future` which maps it back to the world frame.

With the defaults (``H = 16`` at 5 Hz = 3.2 s, ``n_fft = 8``, ``hop = 2``, centred) the
spectrogram has ``Ω = n_fft // 2 + 1 = 5`` frequency components and ``M = 1 + H // hop =
9`` time frames; Hann with hop ``n_fft / 4`` satisfies the NOLA condition, so the round
trip is exact up to float32 rounding.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

# re-exported from their torch-free home
from intent_decision.features.spectral_config import HCOS as HCOS
from intent_decision.features.spectral_config import HSIN as HSIN
from intent_decision.features.spectral_config import HVX as HVX
from intent_decision.features.spectral_config import HVY as HVY
from intent_decision.features.spectral_config import HX as HX
from intent_decision.features.spectral_config import HY as HY
from intent_decision.features.spectral_config import SpectralConfig as SpectralConfig


@functools.lru_cache(maxsize=16)
def _cached_window(kind: str, n_fft: int) -> torch.Tensor:
    fn = torch.hann_window if kind == "hann" else torch.hamming_window
    return fn(n_fft, periodic=True, dtype=torch.float32)


@functools.lru_cache(maxsize=16)
def _cached_arange(n: int) -> torch.Tensor:
    return torch.arange(n)


def make_window(config: SpectralConfig, device: torch.device | None = None) -> torch.Tensor:
    """The (periodic) analysis/synthesis window of length ``n_fft`` (float32, cached:
    treat it as read-only)."""
    win = _cached_window(config.window, config.n_fft)
    return win if device is None or win.device == torch.device(device) else win.to(device)


def _as_tensor(x: np.ndarray | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(dtype)
    return torch.from_numpy(np.ascontiguousarray(x)).to(dtype)


def normalize_history(
    hist: np.ndarray | torch.Tensor,
    mask: np.ndarray | torch.Tensor,
    config: SpectralConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-vehicle normalised, gap-filled history.

    :param hist: ``(..., H, 6)`` world-frame samples, oldest first.
    :param mask: ``(..., H)`` bool, ``True`` where the sample is observed.
    :return: ``(norm, mask, ref)``: normalised ``(..., H, 6)`` float32, the mask as a
        bool tensor, and the reference position ``(..., 2)`` (latest valid x, y; zeros for
        a vehicle never observed) needed by :func:`normalize_future` /
        :func:`denormalize_future`.
    """
    h = _as_tensor(hist, torch.float32)
    m = _as_tensor(mask, torch.bool)
    H = h.shape[-2]
    t = _cached_arange(H) if h.device.type == "cpu" else torch.arange(H, device=h.device)
    any_valid = m.any(dim=-1)  # (...)
    # index of the last valid sample at or before each step (-1 if none) ...
    idx_before = torch.where(m, t, -1).cummax(dim=-1).values
    # ... and of the first valid sample overall (for leading gaps)
    first = torch.where(m, t, H).min(dim=-1, keepdim=True).values
    src = torch.where(idx_before >= 0, idx_before, first.expand_as(idx_before))
    src = src.clamp(0, H - 1)
    last = idx_before[..., -1:].clamp(0, H - 1)  # latest valid index
    gathered = torch.gather(h, -2, src.unsqueeze(-1).expand_as(h))
    steps = (t - src).to(torch.float32).unsqueeze(-1) * config.dt  # (..., H, 1)
    filled_pos = gathered[..., HX : HY + 1] + gathered[..., HVX : HVY + 1] * steps
    pos = torch.where(m.unsqueeze(-1), h[..., HX : HY + 1], filled_pos)
    rest = torch.where(m.unsqueeze(-1), h[..., HVX:], gathered[..., HVX:])
    ref = torch.gather(h[..., HX : HY + 1], -2, last.unsqueeze(-1).expand(*last.shape, 2))
    ref = ref.squeeze(-2) * any_valid.unsqueeze(-1)
    norm = torch.cat(
        [
            (pos - ref.unsqueeze(-2)) / config.position_scale,
            rest[..., :2] / config.velocity_scale,
            rest[..., 2:],
        ],
        dim=-1,
    )
    norm = norm * any_valid.unsqueeze(-1).unsqueeze(-1)
    return norm, m, ref


def normalize_future(
    future: np.ndarray | torch.Tensor, ref: torch.Tensor, config: SpectralConfig
) -> torch.Tensor:
    """Normalise future samples ``(..., H, 6)`` with the history's reference ``(..., 2)``."""
    f = _as_tensor(future, torch.float32)
    return torch.cat(
        [
            (f[..., HX : HY + 1] - ref.unsqueeze(-2)) / config.position_scale,
            f[..., HVX : HVY + 1] / config.velocity_scale,
            f[..., HSIN:],
        ],
        dim=-1,
    )


def denormalize_future(
    norm: torch.Tensor, ref: torch.Tensor, config: SpectralConfig
) -> torch.Tensor:
    """Inverse of :func:`normalize_future`: world-frame ``(..., H, 6)``."""
    return torch.cat(
        [
            norm[..., HX : HY + 1] * config.position_scale + ref.unsqueeze(-2),
            norm[..., HVX : HVY + 1] * config.velocity_scale,
            norm[..., HSIN:],
        ],
        dim=-1,
    )


def constant_velocity_future(last: torch.Tensor, config: SpectralConfig) -> torch.Tensor:
    """Constant-velocity extrapolation over ``[t+1, t+H]`` of a normalised sample.

    :param last: ``(..., 6)`` the latest (gap-filled) sample of a normalised history
        (:func:`normalize_history`'s ``norm[..., -1, :]``).
    :return: ``(..., H, 6)`` normalised future: positions advance by the sample's
        velocity (``v · dt`` per step, in the normalised units), velocity and heading stay.
        The base that a ``residual_cv`` trajectory decoder adds its prediction to.
    """
    k = torch.arange(1, config.horizon + 1, dtype=last.dtype, device=last.device)
    step = (
        config.velocity_scale * config.dt / config.position_scale
    )  # norm. pos per (norm. v · step)
    pos = last[..., None, HX : HY + 1] + last[..., None, HVX : HVY + 1] * (k[:, None] * step)
    rest = last[..., None, HVX:].expand(*last.shape[:-1], config.horizon, 4)
    return torch.cat([pos, rest], dim=-1)


def stft(
    x: torch.Tensor, config: SpectralConfig, window: torch.Tensor | None = None
) -> torch.Tensor:
    """Complex spectrogram ``(..., F, Ω, M)`` of a signal ``(..., H, F)`` (per feature)."""
    if window is None:
        window = make_window(config, x.device)
    lead = x.shape[:-2]
    H, F = x.shape[-2], x.shape[-1]
    sig = x.transpose(-1, -2).reshape(-1, H)  # (B*F, H)
    spec = torch.stft(
        sig,
        n_fft=config.n_fft,
        hop_length=config.hop_length,
        win_length=config.n_fft,
        window=window,
        center=True,
        pad_mode="reflect",
        normalized=False,
        onesided=True,
        return_complex=True,
    )
    return spec.reshape(*lead, F, spec.shape[-2], spec.shape[-1])


def istft(
    spec: torch.Tensor, config: SpectralConfig, window: torch.Tensor | None = None
) -> torch.Tensor:
    """Time signal ``(..., H, F)`` from a complex spectrogram ``(..., F, Ω, M)``."""
    if window is None:
        window = make_window(config, spec.device if spec.is_complex() else None)
    lead = spec.shape[:-3]
    F, n_freq, n_frames = spec.shape[-3:]
    sig = torch.istft(
        spec.reshape(-1, n_freq, n_frames),
        n_fft=config.n_fft,
        hop_length=config.hop_length,
        win_length=config.n_fft,
        window=window,
        center=True,
        normalized=False,
        onesided=True,
        length=config.horizon,
    )
    return sig.reshape(*lead, F, config.horizon).transpose(-1, -2)


# ---------------------------------------------------------------- matrix STFT / ISTFT
# For a fixed config, the (centred, reflect-padded) STFT and the ISTFT are fixed linear
# maps between H time samples and the Ω·M·2 real+imag spectrogram values of one feature.
# They are materialised once, by applying the reference ``torch.stft`` / ``torch.istft``
# (float64) to identity bases, and applied by one matmul; ``stft`` / ``istft`` above stay
# the reference implementation (tests check the two agree to float32 rounding).


@functools.lru_cache(maxsize=16)
def _stft_matrix(config: SpectralConfig) -> torch.Tensor:
    win = _cached_window(config.window, config.n_fft).double()
    basis = torch.eye(config.horizon, dtype=torch.float64)  # (H, H): one impulse per row
    spec = stft(basis.unsqueeze(-1), config, win)[:, 0]  # (H, Ω, M) complex128
    return torch.view_as_real(spec).reshape(config.horizon, -1).float().contiguous()


@functools.lru_cache(maxsize=16)
def _istft_matrix(config: SpectralConfig) -> torch.Tensor:
    win = _cached_window(config.window, config.n_fft).double()
    q = config.n_freq * config.n_frames * 2
    basis = torch.eye(q, dtype=torch.float64).reshape(q, 1, config.n_freq, config.n_frames, 2)
    sig = istft(torch.view_as_complex(basis), config, win)  # (Q, H, 1)
    return sig[..., 0].float().contiguous()


@functools.lru_cache(maxsize=16)
def _frame_validity_matrix(config: SpectralConfig) -> torch.Tensor:
    return frame_validity(torch.eye(config.horizon, dtype=torch.float32), config).contiguous()


def frame_validity_matrix(config: SpectralConfig) -> torch.Tensor:
    """``(H, M)`` float32 ``V`` with ``mask.float() @ V == frame_validity(mask)`` (cached:
    treat it as read-only)."""
    return _frame_validity_matrix(config)


def stft_matrix(config: SpectralConfig, device: torch.device | None = None) -> torch.Tensor:
    """``(H, Ω·M·2)`` float32 ``A`` with ``x @ A == view_as_real(stft(x)).flatten()`` for one
    feature signal ``x (H,)`` (cached: treat it as read-only)."""
    a = _stft_matrix(config)
    return a if device is None or a.device == torch.device(device) else a.to(device)


def istft_matrix(config: SpectralConfig, device: torch.device | None = None) -> torch.Tensor:
    """``(Ω·M·2, H)`` float32 ``B`` with ``s @ B == istft(s)`` for one feature's flattened
    real+imag spectrogram ``s`` (cached: treat it as read-only)."""
    b = _istft_matrix(config)
    return b if device is None or b.device == torch.device(device) else b.to(device)


def stft_real(x: torch.Tensor, config: SpectralConfig) -> torch.Tensor:
    """Matrix form of ``spectrogram_to_real(stft(x))``: real ``(..., F, Ω, M, 2)`` of a
    signal ``(..., H, F)``."""
    out = x.transpose(-1, -2) @ stft_matrix(config, x.device)  # (..., F, Ω·M·2)
    return out.reshape(*x.shape[:-2], x.shape[-1], config.n_freq, config.n_frames, 2)


def istft_real(real: torch.Tensor, config: SpectralConfig) -> torch.Tensor:
    """Matrix form of ``istft(real_to_spectrogram(real))``: time signal ``(..., H, F)`` of a
    real spectrogram ``(..., F, Ω, M, 2)``."""
    return (real.flatten(-3) @ istft_matrix(config, real.device)).transpose(-1, -2)


def spectrogram_to_real(spec: torch.Tensor) -> torch.Tensor:
    """Complex ``(..., F, Ω, M)`` -> real ``(..., F, Ω, M, 2)`` as ``[real, imag]``."""
    return torch.view_as_real(spec).contiguous()


def real_to_spectrogram(real: torch.Tensor) -> torch.Tensor:
    """Real ``(..., F, Ω, M, 2)`` -> complex ``(..., F, Ω, M)``."""
    return torch.view_as_complex(real.contiguous())


def frame_validity(mask: torch.Tensor, config: SpectralConfig) -> torch.Tensor:
    """Fraction of observed samples under each STFT frame's window, ``(..., M)`` float32."""
    win = make_window(config, mask.device)
    m = mask.to(torch.float32)
    pad = config.n_fft // 2
    padded = torch.nn.functional.pad(m, (pad, pad))  # zero padding: outside is "missing"
    frames = padded.unfold(-1, config.n_fft, config.hop_length)  # (..., M, n_fft)
    return (frames * win).sum(-1) / win.sum()


def history_spectrogram(
    hist: np.ndarray | torch.Tensor, mask: np.ndarray | torch.Tensor, config: SpectralConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Network input: ``(spec_real (K, F, Ω, M, 2), frame_valid (K, M), ref (K, 2))``."""
    norm, m, ref = normalize_history(hist, mask, config)
    fv = m.to(torch.float32) @ _frame_validity_matrix(config).to(m.device)
    return stft_real(norm, config), fv, ref
