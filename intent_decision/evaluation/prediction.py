"""Held-out prediction error of the spectrum attention net: ADE / FDE of its decoded
futures against what the surrounding vehicles then did, beside a constant-velocity
reference on the same samples.

At step ``k`` the predictor's trajectory decoder (display / evaluation only; the planner
never decodes) gives each SV's future world-frame position over ``[k+1, k+H]``. A sample
counts when the same vehicle id is in the vehicle table at every one of those ``H``
steps (it stayed among the observed SVs and the episode went on), as in
:func:`intent_decision.ros.replay.prediction_errors`; so vehicles that leave the
observation early are not scored. ``ADE`` is the mean over the ``H`` steps of the
Euclidean position error, ``FDE`` the error at ``k+H`` [m]. The constant-velocity
reference extrapolates the SV's current position with its current velocity:
``p_k + v_k · h · dt`` for ``h = 1..H``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from intent_decision.features.vehicle_table import ID, PRESENCE, VX, X, Y

#: Positions ``{vehicle id: (x, y)}`` [m] of one step.
Positions = dict[int, np.ndarray]


def positions_of(table: np.ndarray) -> Positions:
    """``{id: (x, y)}`` [m] of the present rows of a vehicle table ``(R, 8)``."""
    table = np.asarray(table, dtype=np.float64)
    rows = table[table[:, PRESENCE] > 0.5]
    return {int(r[ID]): r[X : Y + 1] for r in rows}


def step_errors(
    positions: Sequence[Positions],
    predictions: Sequence[tuple[np.ndarray, np.ndarray] | None],
) -> np.ndarray:
    """Euclidean position error [m] of every scored sample at every horizon step of one
    episode, ``(S, H)``.

    :param positions: per step ``k``, the positions of the vehicles present at ``k``.
    :param predictions: per step ``k``, ``(ids (n,), xy (n, H, 2))`` predicted at ``k``
        for ``[k+1, k+H]`` (world frame), or ``None``.
    :return: one row per sample whose vehicle is present at all ``H`` following steps;
        column ``h`` is the error at ``k+1+h``.
    """
    rows: list[np.ndarray] = []
    H = 0
    for k, pred in enumerate(predictions):
        if pred is None:
            continue
        ids, xy = pred
        H = xy.shape[1]
        if k + H >= len(positions):
            continue
        for vid, future in zip(np.asarray(ids).astype(int), xy, strict=True):
            truth = [positions[k + 1 + h].get(int(vid)) for h in range(H)]
            if any(t is None for t in truth):
                continue
            rows.append(np.linalg.norm(np.asarray(future, np.float64) - np.stack(truth), axis=1))
    return np.stack(rows) if rows else np.zeros((0, H))


def episode_errors(
    positions: Sequence[Positions],
    predictions: Sequence[tuple[np.ndarray, np.ndarray] | None],
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample ADE and FDE [m] of one episode (see :func:`step_errors`)."""
    err = step_errors(positions, predictions)
    if not len(err):
        return np.zeros(0), np.zeros(0)
    return err.mean(axis=1), err[:, -1]


def constant_velocity(table: np.ndarray, rows: np.ndarray, horizon: int, dt: float) -> np.ndarray:
    """Constant-velocity futures ``(n, H, 2)`` [m] of ``table[rows]`` over ``[k+1, k+H]``.

    :param dt: time between steps [s].
    """
    r = np.asarray(table, dtype=np.float64)[rows]
    steps = dt * np.arange(1, horizon + 1)[None, :, None]  # [s]
    return r[:, None, X : Y + 1] + r[:, None, VX : VX + 2] * steps


def summarize_errors(err: np.ndarray) -> dict:
    """``samples``, mean ADE / FDE [m], the ADE's 95% interval half-width [m] and the
    mean error at each horizon step ``by_step_m`` [m] of step errors ``(S, H)``."""
    n = len(err)
    if n == 0:
        return {
            "samples": 0,
            "ade_m": float("nan"),
            "fde_m": float("nan"),
            "ade_ci95_m": 0.0,
            "by_step_m": [],
        }
    ade = err.mean(axis=1)
    half = 1.96 * float(np.std(ade, ddof=1)) / np.sqrt(n) if n > 1 else 0.0
    return {
        "samples": int(n),
        "ade_m": float(np.mean(ade)),
        "fde_m": float(np.mean(err[:, -1])),
        "ade_ci95_m": half,
        "by_step_m": [float(v) for v in err.mean(axis=0)],
    }


def decode_next(agent, buffer, table: np.ndarray) -> np.ndarray:
    """Push ``table`` into ``buffer`` (a predictor's own trajectory buffer, beside any
    policy) and return ``agent``'s decoded futures ``(N, H, 2)`` of its rows 1..N."""
    from intent_decision.models.agent import fit_rows

    tab = fit_rows(table, agent.n_svs)
    buffer.push(tab)
    return agent.decode_trajectories(*agent.sv_histories(buffer, tab))


class PredictionScorer:
    """Wraps a policy for :func:`~intent_decision.evaluation.evaluate.evaluate`: it acts
    exactly as the wrapped policy and scores a predictor's decoded futures per episode.

    The predictor is the policy's own (our method: the policy then decodes for scoring
    only; the decoded futures do not reach the planner), or ``predictor``, an
    :class:`~intent_decision.models.agent.IntentAgent` scored on the traffic of any
    policy (e.g. several checkpoints' predictors on the same ``idle`` episodes, a paired
    comparison).

    Call :meth:`end_episode` after each episode and :meth:`summary` at the end. The
    episode's last table (returned by the final ``env.step``) is not seen by a policy, so
    the last ``H`` decisions of an episode have no complete ground truth and are skipped.
    """

    def __init__(self, policy, predictor=None) -> None:
        from intent_decision.features.trajectory_buffer import TrajectoryBuffer
        from intent_decision.planning.pipeline import IntentAgentPolicy

        self.policy = policy
        self.name = getattr(policy, "name", type(policy).__name__)
        if predictor is None:
            if not isinstance(policy, IntentAgentPolicy) or not policy.agent.use_intentions:
                raise ValueError(
                    "--prediction-error needs a .pt checkpoint of our method (with "
                    "intentions) as the policy, or one given as --predictor"
                )
            self.agent = policy.agent
            policy.decode_at_inference = True
            self._buffer = None
        else:
            if not predictor.use_intentions:
                raise ValueError("--predictor: this checkpoint has no predictor (PPO ablation)")
            self.agent = predictor
            self._buffer = TrajectoryBuffer(predictor.horizon)
        self.horizon = int(self.agent.horizon)
        self.dt = float(self.agent.config.spectral.dt)  # [s]
        self._positions: list[Positions] = []
        self._pred: list[tuple[np.ndarray, np.ndarray] | None] = []
        self._cv: list[tuple[np.ndarray, np.ndarray] | None] = []
        self._err: list[np.ndarray] = []  # per episode, (S, H) step errors
        self._cv_err: list[np.ndarray] = []

    def reset(self, seed: int | None = None) -> None:
        self._positions, self._pred, self._cv = [], [], []
        if self._buffer is not None:
            self._buffer.reset()
        self.policy.reset(seed)

    def _decoded(self, table: np.ndarray) -> np.ndarray | None:
        """Decoded futures ``(N, H, 2)`` of rows 1..N of the step just decided on."""
        if self._buffer is None:
            return self.policy.last_trajectories
        return decode_next(self.agent, self._buffer, table)

    def act(self, table: np.ndarray) -> int:
        action = self.policy.act(table)
        table = np.asarray(table, dtype=np.float32)
        svs = table[1 : 1 + self.agent.n_svs]
        present = np.flatnonzero(svs[:, PRESENCE] > 0.5)
        ids = svs[present, ID]
        xy = self._decoded(table)
        self._positions.append(positions_of(table))
        self._pred.append(None if xy is None else (ids, xy[present]))
        self._cv.append((ids, constant_velocity(svs, present, self.horizon, self.dt)))
        return action

    def end_episode(self) -> None:
        """Score the episode played since the last :meth:`reset`."""
        self._err.append(step_errors(self._positions, self._pred))
        self._cv_err.append(step_errors(self._positions, self._cv))
        self._positions, self._pred, self._cv = [], [], []

    def summary(self) -> dict:
        """``predictor`` and ``constant_velocity`` error summaries, and the horizon."""

        def cat(parts: list[np.ndarray]) -> np.ndarray:
            parts = [p for p in parts if len(p)]
            return np.concatenate(parts) if parts else np.zeros((0, self.horizon))

        return {
            "horizon_steps": self.horizon,
            "horizon_s": self.horizon * self.dt,
            "predictor": summarize_errors(cat(self._err)),
            "constant_velocity": summarize_errors(cat(self._cv_err)),
        }


def format_prediction(summary: dict) -> str:
    """One line: the predictor's and the constant-velocity reference's ADE / FDE."""
    p, cv = summary["predictor"], summary["constant_velocity"]
    return (
        f"prediction over {summary['horizon_s']:.1f} s, {p['samples']} samples: "
        f"ADE {p['ade_m']:.2f} m (±{p['ade_ci95_m']:.2f}), FDE {p['fde_m']:.2f} m; "
        f"constant velocity ADE {cv['ade_m']:.2f} m, FDE {cv['fde_m']:.2f} m"
    )
