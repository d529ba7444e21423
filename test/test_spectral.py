"""Spectral features: STFT/ISTFT round trip, normalisation, gap filling, frame validity."""

import numpy as np
import pytest
import torch

from intent_decision.features.spectral import (
    SpectralConfig,
    denormalize_future,
    frame_validity,
    history_spectrogram,
    istft,
    istft_matrix,
    istft_real,
    normalize_future,
    normalize_history,
    real_to_spectrogram,
    spectrogram_to_real,
    stft,
    stft_matrix,
    stft_real,
)

CFG = SpectralConfig()


def _straight(K=3, H=16, v=10.0, dt=0.2):
    hist = np.zeros((K, H, 6), np.float32)
    hist[:, :, 0] = 100.0 + np.arange(H) * v * dt
    hist[:, :, 1] = 4.0
    hist[:, :, 2] = v
    hist[:, :, 5] = 1.0
    return hist, np.ones((K, H), bool)


def test_shapes_defaults():
    assert (CFG.horizon, CFG.n_fft, CFG.hop_length, CFG.window) == (16, 8, 2, "hann")
    x = torch.randn(4, CFG.horizon, 6)
    spec = stft(x, CFG)
    assert spec.shape == (4, 6, CFG.n_freq, CFG.n_frames) == (4, 6, 5, 9)
    assert spec.is_complex()


@pytest.mark.parametrize("cfg", [CFG, SpectralConfig(horizon=20, n_fft=8, hop_length=1)])
def test_stft_istft_round_trip(cfg):
    torch.manual_seed(0)
    x = torch.randn(5, cfg.horizon, 6)
    real = spectrogram_to_real(stft(x, cfg))
    assert real.shape[-1] == 2
    y = istft(real_to_spectrogram(real), cfg)
    assert y.shape == x.shape
    assert torch.allclose(x, y, atol=1e-5)


def test_normalisation_reference_and_scales():
    hist, mask = _straight()
    norm, _, ref = normalize_history(hist, mask, CFG)
    assert torch.allclose(ref, torch.tensor([[100.0 + 15 * 2.0, 4.0]] * 3))
    assert torch.allclose(norm[:, -1, :2], torch.zeros(3, 2))  # latest position is the origin
    assert torch.allclose(norm[:, :, 2], torch.full((3, 16), 10.0 / CFG.velocity_scale))
    fut = torch.from_numpy(hist) + torch.tensor([30.0, 0, 0, 0, 0, 0])
    back = denormalize_future(normalize_future(fut, ref, CFG), ref, CFG)
    assert torch.allclose(back, fut, atol=1e-4)


def test_missing_samples_constant_velocity_fill():
    hist, mask = _straight()
    mask[0, :6] = False  # short history (appeared 10 steps ago)
    mask[1, 8:10] = False  # occluded for two steps
    garbage = hist.copy()
    garbage[~mask] = 1e4  # values under the mask must not matter
    full, _, _ = normalize_history(hist, np.ones_like(mask), CFG)
    norm, _, _ = normalize_history(garbage, mask, CFG)
    assert torch.allclose(norm, full, atol=1e-5)  # straight constant-speed line is recovered
    mask[2] = False
    norm, _, ref = normalize_history(garbage, mask, CFG)
    assert torch.all(norm[2] == 0) and torch.all(ref[2] == 0)


def test_frame_validity_and_network_input():
    hist, mask = _straight(K=2)
    mask[1, :8] = False
    fv = frame_validity(torch.from_numpy(mask), CFG)
    assert fv.shape == (2, CFG.n_frames)
    assert fv[1, 0] == 0 and fv[1, 6] == pytest.approx(1.0)
    spec, fv2, ref = history_spectrogram(hist, mask, CFG)
    assert spec.shape == (2, 6, 5, 9, 2) and spec.dtype == torch.float32
    assert torch.allclose(fv, fv2, atol=1e-6) and ref.shape == (2, 2)  # matrix form


def test_invalid_config():
    with pytest.raises(ValueError):
        SpectralConfig(hop_length=8).validate()
    with pytest.raises(ValueError):
        SpectralConfig(window="boxcar").validate()


@pytest.mark.parametrize(
    "cfg",
    [CFG, SpectralConfig(horizon=20, n_fft=8, hop_length=1), SpectralConfig(window="hamming")],
)
def test_matrix_stft_istft_match_torch_reference(cfg):
    """The precomputed STFT / ISTFT / frame-validity matrices equal the torch reference."""
    torch.manual_seed(0)
    x = torch.randn(5, cfg.horizon, 6) * 3
    assert torch.allclose(stft_real(x, cfg), spectrogram_to_real(stft(x, cfg)), atol=2e-6)
    real = torch.randn(5, 6, cfg.n_freq, cfg.n_frames, 2)
    assert torch.allclose(istft_real(real, cfg), istft(real_to_spectrogram(real), cfg), atol=1e-6)
    assert torch.allclose(istft_real(stft_real(x, cfg), cfg), x, atol=1e-5)  # round trip
    assert stft_matrix(cfg).shape == (cfg.horizon, cfg.n_freq * cfg.n_frames * 2)
    assert istft_matrix(cfg).shape == (cfg.n_freq * cfg.n_frames * 2, cfg.horizon)
    mask = torch.rand(5, cfg.horizon) > 0.3
    _, fv, _ = history_spectrogram(x.numpy(), mask.numpy(), cfg)
    assert torch.allclose(fv, frame_validity(mask, cfg), atol=1e-6)
