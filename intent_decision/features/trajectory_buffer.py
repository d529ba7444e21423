"""Per-vehicle trajectory buffer of horizon H (the paper's B_t / T_{ego,i}).

A ring of the last ``H`` kinematic samples of every vehicle, keyed by its stable id.
A vehicle missing from a step gets a *missing* sample there (mask ``False``); a vehicle
unseen for ``H`` consecutive steps is forgotten. Histories come out oldest first, newest
last, so ``hist[:, -1]`` is the current step.
"""

from __future__ import annotations

import numpy as np

from intent_decision.features.vehicle_table import ID, KINEMATICS, N_FEATURES, PRESENCE


class TrajectoryBuffer:
    """Ring buffer of kinematic histories keyed by vehicle id.

    :param horizon: number of steps H kept per vehicle.
    :param n_features: features per sample (6: x, y, vx, vy, sin ψ, cos ψ).
    """

    def __init__(self, horizon: int, n_features: int = N_FEATURES) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.horizon = int(horizon)
        self.n_features = int(n_features)
        self._data: dict[int, np.ndarray] = {}  # id -> (H, F) ring
        self._valid: dict[int, np.ndarray] = {}  # id -> (H,) ring of bool
        self._step = -1  # index of the newest step pushed

    def reset(self) -> None:
        """Forget every vehicle (call at episode start)."""
        self._data.clear()
        self._valid.clear()
        self._step = -1

    @property
    def step(self) -> int:
        """Number of pushes since the last reset, minus one."""
        return self._step

    def __len__(self) -> int:
        return len(self._data)

    def __contains__(self, vehicle_id: int) -> bool:
        return int(vehicle_id) in self._data

    def push(self, table: np.ndarray) -> None:
        """Append one step: the kinematics of every present row of a vehicle table."""
        self._step += 1
        slot = self._step % self.horizon
        for valid in self._valid.values():
            valid[slot] = False
        present = table[:, PRESENCE] > 0.5
        for row in table[present]:
            vid = int(row[ID])
            if vid not in self._data:
                self._data[vid] = np.zeros((self.horizon, self.n_features), dtype=np.float32)
                self._valid[vid] = np.zeros(self.horizon, dtype=bool)
            self._data[vid][slot] = row[KINEMATICS]
            self._valid[vid][slot] = True
        stale = [vid for vid, valid in self._valid.items() if not valid.any()]
        for vid in stale:
            del self._data[vid], self._valid[vid]

    def histories(self, ids: np.ndarray | list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Histories of the given ids, oldest first.

        :param ids: vehicle ids, shape ``(K,)``.
        :return: ``(hist, mask)`` of shapes ``(K, H, F)`` float32 and ``(K, H)`` bool;
            unknown ids and steps before the first push are all-missing (zeros, ``False``).
        """
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        hist = np.zeros((len(ids), self.horizon, self.n_features), dtype=np.float32)
        mask = np.zeros((len(ids), self.horizon), dtype=bool)
        if self._step < 0:
            return hist, mask
        # ring slot of the oldest..newest step
        order = (np.arange(self._step + 1, self._step + 1 + self.horizon)) % self.horizon
        for k, vid in enumerate(ids):
            data = self._data.get(int(vid))
            if data is None:
                continue
            hist[k] = data[order]
            mask[k] = self._valid[int(vid)][order]
        if self._step + 1 < self.horizon:  # slots never written in this episode
            mask[:, : self.horizon - (self._step + 1)] = False
        return hist, mask

    def sv_histories(self, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Histories ``(N, H, F)`` and masks ``(N, H)`` of a table's rows 1..N (the SVs).

        Padding rows (presence 0) come out all-missing, whatever their id column holds.
        """
        svs = np.asarray(table)[1:]
        present = svs[:, PRESENCE] > 0.5
        hist, mask = self.histories(svs[:, ID].astype(np.int64))
        mask[~present] = False
        hist[~present] = 0.0
        return hist, mask
