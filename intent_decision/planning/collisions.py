"""The interactive planner's collision test: the ego's candidate rollouts against the SVs'
rolled-out positions, at every simulation frame between the rollout's steps (highway-env
tests collisions at 15 Hz; at the 0.2 s steps alone two vehicles crossing at 8 m/s each
can overlap in between and be more than 0.5 m apart at both samples).

:meth:`CollisionTest.hits` is the test the planner runs: the separating-axis gap of the
two vehicles' rectangles only at the steps where their centres can come close enough for
it to fall below the margin. :meth:`CollisionTest.gaps` is the same test at every sample,
which the planner reads only where it needs the clearance (the all-unsafe fallback); the
two give the same first colliding step (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from intent_decision.planning.road_model import LENGTH, WIDTH
from intent_decision.planning.traffic import rect_gap


@dataclass(frozen=True)
class CollisionTest:
    """Collisions between the ego's rollouts and the SVs' over ``steps`` steps."""

    margin: float
    """Clearance between two rectangles that still counts as a collision [m]."""
    steps: int
    """Steps of a rollout [-]."""
    frames: int = 1
    """Simulation frames per step at which the test is made (1: at the steps only)."""

    def frames_at(
        self, x0: np.ndarray, x: np.ndarray, h0: np.ndarray, h: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(..., T, 2)`` [m] and headings ``(..., T)`` [rad] at the steps, from
        ``x0`` ``(..., 2)`` / ``h0`` ``(...)`` now, interpolated at every frame:
        ``(..., frames T, 2)`` and ``(..., frames T)`` (unchanged with one frame)."""
        f = self.frames
        if f == 1:
            return x, h
        xp = np.concatenate([x0[..., None, :], x[..., :-1, :]], axis=-2)
        hp = np.concatenate([h0[..., None], h[..., :-1]], axis=-1)
        frac = np.arange(1, f + 1) / f  # (F,)
        dx = x - xp
        dh = (h - hp + np.pi) % (2 * np.pi) - np.pi
        xs = xp[..., None, :] + frac[:, None] * dx[..., None, :]  # (..., T, F, 2)
        hs = hp[..., None] + frac * dh[..., None]
        return xs.reshape(*x.shape[:-2], -1, 2), hs.reshape(*h.shape[:-1], -1)

    def first_hit(self, gaps: np.ndarray) -> np.ndarray:
        """Gaps ``(C, W, N, S)`` [m] (``S``: steps x frames samples) -> the first colliding
        step ``(C, W, N)`` (``steps``: none)."""
        hit = gaps < self.margin
        per = gaps.shape[-1] // self.steps
        return np.where(hit.any(axis=-1), hit.argmax(axis=-1) // per, self.steps)

    def gaps(self, ego: tuple, svs: tuple) -> np.ndarray:
        """Gaps ``(C, W, N, S)`` [m] between the ego and every SV at every sample.
        ``ego``: positions now ``(C, 2)``, at the steps ``(C, T, 2)``, headings now
        ``(C,)`` and at the steps ``(C, T)``; ``svs``: the same with ``(C, W, N)`` in
        front."""
        e_xy, e_h = self.frames_at(*ego)
        f_xy, f_h = self.frames_at(*svs)
        d = f_xy - e_xy[:, None, None]
        return rect_gap(d, e_h[:, None, None], f_h, LENGTH, WIDTH, LENGTH, WIDTH)

    def hits(self, ego: tuple, svs: tuple) -> np.ndarray:
        """:meth:`first_hit` of :meth:`gaps` ``(C, W, N)``, computed only at the steps
        where the two can meet: the rectangles' gap is below ``margin`` only with centres
        closer than ``reach`` (the separating axis bound), and during a step the centres'
        distance stays within the step's relative displacement of its value at the
        step's end."""
        m, t_n, f = self.margin, self.steps, self.frames
        diag = float(np.hypot(LENGTH, WIDTH))
        reach = float(np.hypot(m + (LENGTH + diag) / 2, m + (WIDTH + diag) / 2)) + 1e-6  # [m]
        e0, e_x, eh0, e_hd = ego
        s0, s_x, sh0, s_hd = svs
        d = s_x - e_x[:, None, None]  # (C, W, N, T, 2)
        d_prev = np.concatenate([(s0 - e0[:, None, None])[..., None, :], d[..., :-1, :]], -2)
        near = np.hypot(d[..., 0], d[..., 1]) - np.hypot(*np.moveaxis(d - d_prev, -1, 0)) < reach
        hit = np.full(d.shape[:3], t_n, dtype=np.int64)
        if not near.any():
            return hit
        c, w, n, j = np.nonzero(near)
        frac = np.arange(1, f + 1) / f  # (F,)

        def frames(x0, x, h0, h, idx):  # the frames of the near steps, as frames_at has them
            if f == 1:
                return x[(*idx, j)][:, None], h[(*idx, j)][:, None]
            xp = np.where((j == 0)[:, None], x0[idx], x[(*idx, np.maximum(j - 1, 0))])
            xn = x[(*idx, j)]
            hp = np.where(j == 0, h0[idx], h[(*idx, np.maximum(j - 1, 0))])
            dh = (h[(*idx, j)] - hp + np.pi) % (2 * np.pi) - np.pi
            return xp[:, None] + frac[:, None] * (xn - xp)[:, None], hp[:, None] + frac * dh[
                :, None
            ]

        fe, fhe = frames(e0, e_x, eh0, e_hd, (c,))
        fs, fhs = frames(s0, s_x, sh0, s_hd, (c, w, n))
        gaps = rect_gap(fs - fe, fhe, fhs, LENGTH, WIDTH, LENGTH, WIDTH)  # (K, F)
        met = (gaps < m).any(axis=-1)
        np.minimum.at(hit, (c[met], w[met], n[met]), j[met])
        return hit
