"""Features: the vehicle table, the state matrix S_t, the trajectory buffer, spectral transforms."""

from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.features.vehicle_table import (
    COLUMNS,
    N_COLUMNS,
    N_FEATURES,
    InvalidTableError,
    VehicleTable,
    empty_table,
    validate_table,
)

__all__ = [
    "COLUMNS",
    "N_COLUMNS",
    "N_FEATURES",
    "InvalidTableError",
    "StateMatrixConfig",
    "TrajectoryBuffer",
    "VehicleTable",
    "empty_table",
    "state_matrix",
    "validate_table",
]
