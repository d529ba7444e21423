"""The vehicle table: the one array layout that crosses every boundary.

Every scenario observation, every ``/intent_decision/vehicle_states`` message and every
bag record is a *vehicle table*: one row per vehicle slot, ego first, with the columns
below, in the **world frame** of the scenario (highway-env's road frame: x forward along
the road / east at intersections, y to the right / south, ψ measured from +x towards +y).

========  ==========  =====================================================
column    unit        meaning
========  ==========  =====================================================
presence  {0, 1}      1 if the slot holds a vehicle, 0 for padding
id        integer     stable vehicle id for the whole episode (ego is 0)
x         [m]         position, world frame
y         [m]         position, world frame
vx        [m/s]       velocity, world frame
vy        [m/s]       velocity, world frame
sin_psi   [-]         sine of the heading ψ
cos_psi   [-]         cosine of the heading ψ
========  ==========  =====================================================

The state matrix S_t of the paper (policy input), the trajectory buffer (predictor input)
and the ROS message layout are all derived from this table by the functions in
:mod:`intent_decision.features`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Column names of the vehicle table, in order.
COLUMNS: tuple[str, ...] = ("presence", "id", "x", "y", "vx", "vy", "sin_psi", "cos_psi")
PRESENCE, ID, X, Y, VX, VY, SIN, COS = range(len(COLUMNS))
#: Kinematic feature columns [x, y, vx, vy, sin ψ, cos ψ] (F = 6 in the paper).
KINEMATICS = slice(X, COS + 1)
N_FEATURES = 6
N_COLUMNS = len(COLUMNS)
EGO_ID = 0


@dataclass(frozen=True)
class VehicleTable:
    """A checked view of one vehicle table.

    :param data: array of shape ``(1 + N, 8)``, ego in row 0.
    """

    data: np.ndarray

    def __post_init__(self) -> None:
        validate_table(self.data)

    @property
    def present(self) -> np.ndarray:
        """Boolean mask of occupied rows, shape ``(1 + N,)``."""
        return self.data[:, PRESENCE] > 0.5

    @property
    def ids(self) -> np.ndarray:
        """Integer ids, shape ``(1 + N,)`` (meaningless where not present)."""
        return self.data[:, ID].astype(np.int64)

    @property
    def kinematics(self) -> np.ndarray:
        """Kinematic features ``(1 + N, 6)``."""
        return self.data[:, KINEMATICS]


class InvalidTableError(ValueError):
    """A vehicle table that cannot be used (wrong shape, non-finite, duplicate ids...)."""


def validate_table(table: np.ndarray) -> None:
    """Raise :class:`InvalidTableError` with a one-line reason if ``table`` is malformed.

    Checks: 2-D with 8 columns, at least the ego row, finite values, ego present, presence
    in {0, 1}, no duplicate ids among present rows.
    """
    if not isinstance(table, np.ndarray) or table.ndim != 2 or table.shape[1] != N_COLUMNS:
        shape = getattr(table, "shape", None)
        raise InvalidTableError(f"expected an array of shape (1+N, {N_COLUMNS}), got {shape}")
    if table.shape[0] < 1:
        raise InvalidTableError("table has zero rows (no ego vehicle)")
    if not np.all(np.isfinite(table)):
        raise InvalidTableError("table contains NaN or inf")
    presence = table[:, PRESENCE]
    if not np.all((presence == 0.0) | (presence == 1.0)):
        raise InvalidTableError("presence must be 0 or 1")
    if presence[0] != 1.0:
        raise InvalidTableError("row 0 (ego) is not present")
    ids = table[presence == 1.0, ID]
    if np.any(ids != np.round(ids)) or np.any(ids < 0):
        raise InvalidTableError("ids must be non-negative integers")
    if len(np.unique(ids)) != len(ids):
        raise InvalidTableError("duplicate vehicle ids")


def empty_table(n_vehicles: int) -> np.ndarray:
    """A table of ``1 + n_vehicles`` padding rows (float32), to be filled in."""
    table = np.zeros((1 + n_vehicles, N_COLUMNS), dtype=np.float32)
    table[:, COS] = 1.0
    return table
