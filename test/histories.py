"""Synthetic SV histories shared by the model tests (imported as ``histories``: pytest puts
this directory on ``sys.path``)."""

from __future__ import annotations

import numpy as np


def moving_histories(rng: np.random.Generator, K: int, H: int, lateral_noise: float) -> np.ndarray:
    """``(K, H, 6)`` float32 histories of K vehicles driving along x at constant speeds
    of 5 to 25 [m/s], sampled every 0.2 [s]: x from 0 to 200 [m] on, y from -4 to 12 [m]
    plus normal noise of ``lateral_noise`` [m], vx the speed; vy, sin and cos stay 0 (for
    the caller to fill). Draws from ``rng`` in this order: speeds, x, y, the noise of y."""
    hist = np.zeros((K, H, 6), np.float32)
    v = rng.uniform(5, 25, size=(K, 1))
    hist[:, :, 0] = rng.uniform(0, 200, size=(K, 1)) + np.arange(H) * 0.2 * v
    hist[:, :, 1] = rng.uniform(-4, 12, size=(K, 1)) + rng.normal(0, lateral_noise, (K, H))
    hist[:, :, 2] = v
    return hist
