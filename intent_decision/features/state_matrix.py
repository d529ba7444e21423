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
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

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
    out = np.empty((*table.shape[:-1], N_STATE_COLUMNS), dtype=np.float32)
    ego = table[..., :1, :]
    # SV rows relative to the ego (slices, not fancy indexing: this runs every decision)
    pos = table[..., X : Y + 1] - ego[..., X : Y + 1]
    vel = table[..., VX : VY + 1] - ego[..., VX : VY + 1]
    # ego row: absolute w.r.t. the scenario origin
    pos[..., 0, 0] = ego[..., 0, X] - np.float32(config.origin_x)
    pos[..., 0, 1] = ego[..., 0, Y] - np.float32(config.origin_y)
    vel[..., 0, :] = ego[..., 0, VX : VY + 1]
    out[..., 0] = table[..., PRESENCE]
    np.clip(pos / np.float32(config.position_scale), -1.0, 1.0, out=out[..., 1:3])
    np.clip(vel / np.float32(config.velocity_scale), -1.0, 1.0, out=out[..., 3:5])
    out[..., 5] = table[..., SIN]
    out[..., 6] = table[..., COS]
    out *= table[..., PRESENCE : PRESENCE + 1]
    return out


def state_matrix_torch(table: torch.Tensor, config: StateMatrixConfig) -> torch.Tensor:
    """:func:`state_matrix` in torch, the same float32 operations (so the same bits):
    ``(..., 1 + N, 8)`` -> ``(..., 1 + N, 7)``. Used inside the traced decision graph."""
    import torch  # training only: the module stays torch-free for the runtime

    ego = table[..., :1, :]
    presence = table[..., PRESENCE : PRESENCE + 1]
    pos = table[..., X : Y + 1] - ego[..., X : Y + 1]
    vel = table[..., VX : VY + 1] - ego[..., VX : VY + 1]
    origin = torch.tensor([config.origin_x, config.origin_y], dtype=torch.float32)
    # ego row: absolute w.r.t. the scenario origin (torch.cat: no in-place writes)
    pos = torch.cat([ego[..., X : Y + 1] - origin, pos[..., 1:, :]], dim=-2)
    vel = torch.cat([ego[..., VX : VY + 1], vel[..., 1:, :]], dim=-2)
    out = torch.cat(
        [
            presence,
            torch.clamp(pos / torch.tensor(config.position_scale, dtype=torch.float32), -1, 1),
            torch.clamp(vel / torch.tensor(config.velocity_scale, dtype=torch.float32), -1, 1),
            table[..., SIN : COS + 1],
        ],
        dim=-1,
    )
    return out * presence
