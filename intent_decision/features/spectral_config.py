"""The predictor input's configuration: history length, STFT and normalisation.

Torch-free (the inference runtime reads it without torch); the transforms themselves are
in :mod:`intent_decision.features.spectral`.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Index of each kinematic feature in a history sample (same order as the vehicle table).
HX, HY, HVX, HVY, HSIN, HCOS = range(6)


@dataclass(frozen=True)
class SpectralConfig:
    """History length, STFT parameters and normalisation of the predictor input."""

    horizon: int = 16
    """H: samples of history in, and of predicted future out ([t+1, t+H])."""
    n_fft: int = 8
    """STFT window / FFT length (samples)."""
    hop_length: int = 2
    """STFT hop between time frames (samples)."""
    window: str = "hann"
    """Window function: ``hann`` (periodic) or ``hamming``."""
    position_scale: float = 50.0
    """Distance that maps to 1.0 after subtracting the latest valid position [m]."""
    velocity_scale: float = 20.0
    """Speed that maps to 1.0 [m/s]."""
    dt: float = 0.2
    """Time between samples [s] (1 / the scenario's policy frequency) for
    constant-velocity filling."""

    @property
    def n_freq(self) -> int:
        """Ω: number of one-sided frequency components."""
        return self.n_fft // 2 + 1

    @property
    def n_frames(self) -> int:
        """M: number of time frames (centred STFT)."""
        return 1 + self.horizon // self.hop_length

    def validate(self) -> None:
        """Raise ``ValueError`` for an STFT that cannot be inverted or a bad scale."""
        if self.horizon < 2 or self.n_fft < 2 or self.hop_length < 1:
            raise ValueError(f"invalid STFT sizes: {self}")
        if self.n_fft // 2 >= self.horizon:
            raise ValueError(f"n_fft={self.n_fft} too long for horizon={self.horizon}")
        if self.hop_length > self.n_fft // 2:
            raise ValueError(f"hop_length={self.hop_length} > n_fft/2 breaks invertibility")
        if self.window not in ("hann", "hamming"):
            raise ValueError(f"unknown window {self.window!r} (hann or hamming)")
        if self.position_scale <= 0 or self.velocity_scale <= 0 or self.dt <= 0:
            raise ValueError("position_scale, velocity_scale and dt must be > 0")
