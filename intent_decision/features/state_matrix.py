"""The paper's state matrix S_t (policy input), derived from a vehicle table.

Row 0 is the ego vehicle, rows 1..N the N nearest surrounding vehicles (the scenario
already orders them by distance). Columns: ``[presence, x, y, vx, vy, sin ψ, cos ψ]``.
As in highway-env's ``Kinematics`` observation, the ego row is absolute (relative to the
scenario's origin) and the SV rows are relative to the ego; positions are divided by
``position_scale`` and velocities by ``velocity_scale`` and everything is clipped to
[-1, 1] (except sin/cos, already there). Padding rows are all zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from intent_decision.features.vehicle_table import COS, PRESENCE, SIN, VX, VY, X, Y

STATE_COLUMNS: tuple[str, ...] = ("presence", "x", "y", "vx", "vy", "sin_psi", "cos_psi")
N_STATE_COLUMNS = len(STATE_COLUMNS)


@dataclass(frozen=True)
class StateMatrixConfig:
    """How a vehicle table becomes the normalised state matrix."""

    position_scale: float = 100.0
    """Distance that maps to 1.0 [m]."""
    velocity_scale: float = 20.0
    """Speed that maps to 1.0 [m/s]."""
    origin_x: float = 0.0
    """World x of the point the ego row's position is measured from [m]."""
    origin_y: float = 0.0
    """World y of the point the ego row's position is measured from [m]."""


def state_matrix(table: np.ndarray, config: StateMatrixConfig = StateMatrixConfig()) -> np.ndarray:
    """Normalised state matrix of shape ``(1 + N, 7)`` (float32) from a vehicle table.

    :param table: vehicle table ``(1 + N, 8)`` (or a batch ``(B, 1 + N, 8)``).
    """
    table = np.asarray(table, dtype=np.float32)
    out = np.zeros((*table.shape[:-1], N_STATE_COLUMNS), dtype=np.float32)
    present = table[..., PRESENCE : PRESENCE + 1]
    ego = table[..., :1, :]
    pos = table[..., [X, Y]] - ego[..., [X, Y]]
    vel = table[..., [VX, VY]] - ego[..., [VX, VY]]
    # ego row: absolute w.r.t. the scenario origin
    pos[..., 0, :] = ego[..., 0, [X, Y]] - np.array([config.origin_x, config.origin_y], np.float32)
    vel[..., 0, :] = ego[..., 0, [VX, VY]]
    out[..., 0] = present[..., 0]
    out[..., 1:3] = np.clip(pos / config.position_scale, -1.0, 1.0)
    out[..., 3:5] = np.clip(vel / config.velocity_scale, -1.0, 1.0)
    out[..., 5] = table[..., SIN]
    out[..., 6] = table[..., COS]
    return out * present
