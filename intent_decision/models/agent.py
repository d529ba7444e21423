"""The trained agent at inference time: intentions + maneuver from vehicle tables.

Every host reaches it through the decision pipeline
(:class:`~intent_decision.planning.pipeline.DecisionPipeline`: ``evaluate`` and the ROS
nodes alike), which keeps the per-episode state; :class:`IntentAgent` itself is
stateless between calls apart from its weights.

The agent fits tables and intentions to the model's ``N`` rows, builds state matrices and
takes the maneuver from the logits; the networks run in one
:class:`~.backends.InferenceBackend` (``backend``: a name of
:data:`~.backends.BACKENDS`, ``numpy`` by default, or ``torch``; from the checkpoint's
``inference.backend`` unless given).

Determinism: every path is float32, no op is nondeterministic, each call runs with a
fixed batch shape (always all ``N`` rows, padding masked out), and
``torch.set_num_threads`` is set from the checkpoint's ``inference.torch_threads``
(default 1) when an agent is loaded. Two processes with the same backend fed the same
float32 tables therefore compute the same intentions and actions bit for bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from intent_decision.features.state_matrix import StateMatrixConfig, state_matrix
from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.features.vehicle_table import N_COLUMNS, PRESENCE
from intent_decision.models.backends import BACKENDS, InferenceBackend, make_backend
from intent_decision.models.config import ModelConfig, with_plan
from intent_decision.models.numpy_engine import softmax
from intent_decision.models.runtime import SUFFIX as RUNTIME_SUFFIX
from intent_decision.models.runtime import (
    CheckpointMismatchError,
    RuntimeWeights,
    load_runtime,
    runtime_weights,
)

if TYPE_CHECKING:
    from intent_decision.models.checkpoint import Checkpoint
    from intent_decision.models.networks import IntentModel


def _load_checkpoint(path: str | Path, scenario: str | None) -> Checkpoint:
    """:func:`~.checkpoint.load_checkpoint` (torch, imported here: a node running runtime
    weights never imports it)."""
    try:
        from intent_decision.models.checkpoint import load_checkpoint
    except ImportError as exc:
        raise CheckpointMismatchError(
            f"{path}: a .pt checkpoint needs torch ({exc}); install the full kit "
            "(pip install 'intent_decision[train]') or convert it: intent-decision export "
            f"{path} --out weights.npz"
        ) from None
    return load_checkpoint(path, scenario)


def fit_rows(table: np.ndarray, n_svs: int) -> np.ndarray:
    """A float32 table with exactly ``1 + n_svs`` rows (nearest kept, padding added)."""
    table = np.asarray(table, dtype=np.float32)
    if table.ndim != 2 or table.shape[1] != N_COLUMNS:
        raise ValueError(f"expected a vehicle table (1+N, {N_COLUMNS}), got {table.shape}")
    rows = 1 + n_svs
    if table.shape[0] == rows:
        return table
    if table.shape[0] > rows:
        return np.ascontiguousarray(table[:rows])
    out = np.zeros((rows, N_COLUMNS), dtype=np.float32)
    out[: table.shape[0]] = table
    return out


def fit_intentions(intentions: np.ndarray | None, n_svs: int, dim: int) -> np.ndarray:
    """``(n_svs, dim)`` float32 intentions (None -> zeros; extra rows cut, missing zero)."""
    out = np.zeros((n_svs, dim), dtype=np.float32)
    if intentions is None:
        return out
    p = np.asarray(intentions, dtype=np.float32)
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"expected intentions of shape (N, {dim}), got {p.shape}")
    n = min(n_svs, p.shape[0])
    out[:n] = p[:n]
    return out


class IntentAgent:
    """Spectrum attention net + PPO planner loaded from one checkpoint.

    :ivar scenario: scenario it runs on: the checkpoint's, or the one :meth:`load` names.
    :ivar horizon: H, history length (and prediction horizon) in steps.
    :ivar intention_dim: D, width of one SV's intention vector.
    :ivar n_svs: N, SV rows the planner expects.
    :ivar use_intentions: False for the PPO ablation (intentions are ignored by :meth:`act`;
        a ``plan_features`` ablation takes the plan alone).
    :ivar plan_features: the policy also takes the candidate maneuvers' prediction-based
        check (:meth:`act`'s ``plan``; ``ours_plan``).
    :ivar decode_at_inference: whether the evaluation policy also decodes trajectories
        (:class:`~intent_decision.planning.pipeline.IntentAgentPolicy`).
    :ivar backend: the backend's name, ``numpy`` or ``torch`` (:data:`~.backends.BACKENDS`).
    :ivar runtime: the :class:`~.backends.InferenceBackend` that runs the networks.
    """

    def __init__(
        self,
        model: IntentModel | None,
        *,
        scenario: str,
        state_matrix_config: StateMatrixConfig,
        method: str = "ours",
        decode_at_inference: bool = False,
        torch_threads: int = 1,
        path: Path | None = None,
        backend: str = BACKENDS[0],
        weights: RuntimeWeights | None = None,
    ) -> None:
        if (model is None) == (weights is None):
            raise ValueError("an agent runs a torch model or runtime weights, one of the two")
        self.config: ModelConfig = model.config if model is not None else weights.model_config
        # first: an unknown backend name raises ValueError before anything is set
        self.runtime: InferenceBackend = make_backend(
            backend,
            model,
            state_matrix_config,
            None if weights is None else weights.arrays,
            self.config,
        )
        self.backend = self.runtime.name
        if model is not None:
            import torch

            torch.set_num_threads(max(1, int(torch_threads)))
            model.eval()
        self.model = model
        """The torch model (None for runtime weights: :attr:`weights`)."""
        self.weights = weights
        """The runtime weights (``.npz``; None for a torch checkpoint)."""
        self.scenario = scenario
        self.method = method
        self.state_matrix_config = state_matrix_config
        self.decode_at_inference = bool(decode_at_inference)
        self.torch_threads = int(torch_threads)
        self.path = path
        self._refresh_attributes()

    def _refresh_attributes(self) -> None:
        cfg = self.config
        self.horizon = cfg.horizon
        self.intention_dim = cfg.intention_dim
        self.n_svs = cfg.n_svs
        self.use_intentions = cfg.use_intentions
        self.decision_period = int(cfg.decision_period)
        self.plan_features = bool(cfg.plan_features)

    @classmethod
    def load(
        cls, path: str | Path, scenario: str | None = None, backend: str | None = None
    ) -> IntentAgent:
        """Load a ``.pt`` checkpoint (torch; :func:`~.checkpoint.load_checkpoint`) or a
        ``.npz`` runtime file (no torch; :func:`~.runtime.load_runtime`); ``backend``
        overrides the saved ``inference.backend`` (default ``numpy``; runtime files run on
        ``numpy`` only)."""
        if Path(path).suffix == RUNTIME_SUFFIX:
            w = load_runtime(path, scenario)
            return cls(
                None,
                scenario=scenario or w.scenario,
                state_matrix_config=w.state_matrix,
                method=w.method,
                decode_at_inference=bool(w.inference.get("decode_at_inference", False)),
                path=Path(path),
                backend=backend or BACKENDS[0],
                weights=w,
            )
        ckpt = _load_checkpoint(path, scenario)
        return cls(
            ckpt.model,
            scenario=scenario or ckpt.scenario,
            state_matrix_config=ckpt.state_matrix,
            method=ckpt.method,
            decode_at_inference=bool(ckpt.inference.get("decode_at_inference", False)),
            torch_threads=int(ckpt.inference.get("torch_threads", 1)),
            path=Path(path),
            backend=backend or str(ckpt.inference.get("backend", BACKENDS[0])),
        )

    def weights_crc32(self) -> str:
        """CRC-32 of the weights running now, as 8 hex digits: of the model's state dict
        (:func:`~.checkpoint.weights_crc32`) or of the runtime file's arrays."""
        if self.weights is not None:
            return self.weights.crc32
        from intent_decision.models.checkpoint import weights_crc32

        return weights_crc32(self.model)

    def prepare(self, *graphs: str) -> None:
        """Build what the backend needs before the first call: the named traced graphs
        (:meth:`~.traced.TracedGraphs.prepare`) for ``torch``; nothing for ``numpy``
        (its fused weights are built with the agent)."""
        self.runtime.prepare(*graphs)

    def read(self, path: str | Path) -> Checkpoint | RuntimeWeights:
        """Read and check the weights of ``path`` for this agent, without applying them
        (the disk read: the ROS nodes read outside their lock and :meth:`apply` inside it).
        An agent running runtime weights takes a ``.pt`` too (fused here: needs torch).

        :raises CheckpointMismatchError: weights of another scenario or model config, or a
            ``.npz`` for an agent running a torch model.
        """
        runtime = Path(path).suffix == RUNTIME_SUFFIX
        if runtime and self.weights is None:
            raise CheckpointMismatchError(
                f"{path}: runtime weights (.npz) for an agent running a torch checkpoint "
                "(.pt); load it instead"
            )
        if runtime:
            loaded: Checkpoint | RuntimeWeights = load_runtime(path, self.scenario)
        else:
            loaded = _load_checkpoint(path, self.scenario)
            if self.weights is not None:  # the runtime engine runs its fused arrays
                loaded = runtime_weights(loaded)
        if loaded.model_config != self.config:
            raise CheckpointMismatchError(
                f"{path}: model config differs from the loaded agent's; load it instead"
            )
        return loaded

    def apply(self, loaded: Checkpoint | RuntimeWeights, path: str | Path) -> None:
        """Swap in weights :meth:`read` returned, in place."""
        if isinstance(loaded, RuntimeWeights):
            self.runtime.engine.load(loaded.arrays)
            self.weights = loaded
        else:
            self.model.load_state_dict(loaded.model.state_dict())
        self.state_matrix_config = loaded.state_matrix
        self.runtime.refresh(loaded.state_matrix)
        self.path = Path(path)

    def reload(self, path: str | Path) -> None:
        """Swap in the weights of another checkpoint of the same config, in place."""
        self.apply(self.read(path), path)

    # ----------------------------------------------------------------- predictor
    def _check_hist(self, hist: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hist = np.asarray(hist, dtype=np.float32)
        mask = np.asarray(mask, dtype=bool)
        if hist.ndim != 3 or hist.shape[1:] != (self.horizon, 6) or mask.shape != hist.shape[:2]:
            raise ValueError(
                f"expected hist (K, {self.horizon}, 6) and mask (K, {self.horizon}), "
                f"got {hist.shape} and {mask.shape}"
            )
        return hist, mask

    def predict_intentions(self, hist: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Intentions ``(K, D)`` float32 of K histories ``(K, H, 6)`` with mask ``(K, H)``."""
        hist, mask = self._check_hist(hist, mask)
        if hist.shape[0] == 0:
            return np.zeros((0, self.intention_dim), dtype=np.float32)
        return self.runtime.predict(hist, mask)

    def decode_trajectories(self, hist: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Predicted future world-frame ``x, y`` over ``[t+1, t+H]``, ``(K, H, 2)`` float32."""
        return self.predict_and_decode(hist, mask)[1]

    def predict_and_decode(
        self, hist: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict_intentions` and :meth:`decode_trajectories` in one pass of the
        predictor: ``(intentions (K, D), x, y (K, H, 2))`` float32 (a ``plan_features``
        policy's inputs before its actor runs on them)."""
        hist, mask = self._check_hist(hist, mask)
        if hist.shape[0] == 0:
            return (
                np.zeros((0, self.intention_dim), dtype=np.float32),
                np.zeros((0, self.horizon, 2), dtype=np.float32),
            )
        return self.runtime.predict_and_decode(hist, mask)

    def intentions_for_table(self, buffer: TrajectoryBuffer, table: np.ndarray) -> np.ndarray:
        """Intentions ``(N, D)`` of table rows 1..N from ``buffer`` (zeros for padding rows).

        ``buffer`` must already hold the current step (``buffer.push(table)`` first).
        """
        if buffer.horizon != self.horizon:
            raise ValueError(f"buffer horizon {buffer.horizon} != agent horizon {self.horizon}")
        table = np.asarray(table, dtype=np.float32)
        hist, mask = self.sv_histories(buffer, table)
        return self.predict_intentions(hist, mask)

    def sv_histories(
        self, buffer: TrajectoryBuffer, table: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Histories ``(N, H, 6)`` and masks ``(N, H)`` of rows 1..N (padding rows all-missing)."""
        return buffer.sv_histories(np.asarray(table, dtype=np.float32))

    def decide(
        self, table: np.ndarray, hist: np.ndarray, mask: np.ndarray, decode: bool = False
    ) -> tuple:
        """``(intentions (N, D), maneuver)`` of a ``(1+N, 8)`` table and its SV histories in
        one pass, plus the decoded trajectories ``(N, H, 2)`` with ``decode``: the same
        numbers as :meth:`predict_intentions`, :meth:`decode_trajectories` and :meth:`act`."""
        hist, mask = self._check_hist(hist, mask)
        p, logits, *xy = self.runtime.decide(hist, mask, fit_rows(table, self.n_svs), decode)
        return (p, int(np.argmax(logits)), *xy)

    # ------------------------------------------------------------------- planner
    def _logits(
        self, table: np.ndarray, intentions: np.ndarray | None, plan: np.ndarray | None = None
    ) -> np.ndarray:
        """Maneuver logits ``(5,)`` of a table and intentions (padding rows get P = 0)."""
        tab = fit_rows(table, self.n_svs)
        s = state_matrix(tab, self.state_matrix_config)[None]
        p = fit_intentions(intentions, self.n_svs, self.intention_dim)
        p[tab[1:, PRESENCE] <= 0.5] = 0.0
        if self.plan_features:
            if plan is None:
                raise ValueError(
                    "this checkpoint's policy takes plan features (plan_features): pass "
                    "plan, the candidates' PredictionShield.clearances"
                )
            p = with_plan(p, np.asarray(plan, dtype=np.float32))
        return self.runtime.actor(s, p[None])[0]

    def action_probabilities(
        self, table: np.ndarray, intentions: np.ndarray | None, plan: np.ndarray | None = None
    ) -> np.ndarray:
        """Probabilities of the 5 maneuvers ``(5,)`` float32."""
        logits = self._logits(table, intentions, plan)
        return softmax(logits.astype(np.float32), axis=-1)

    def act(
        self,
        table: np.ndarray,
        intentions: np.ndarray | None = None,
        deterministic: bool = True,
        rng: np.random.Generator | None = None,
        plan: np.ndarray | None = None,
    ) -> int:
        """The maneuver (0..4) for a vehicle table ``(1+N, 8)`` and intentions ``(N, D)``.

        Rows of ``intentions`` correspond to table rows 1..N (padding rows are zeroed);
        ``None`` means no prediction is available (zeros). ``deterministic`` takes the
        arg-max; otherwise a sample is drawn with ``rng`` (default: a fresh seeded 0).
        ``plan`` ``(5,)``: the candidates' check, required by ``plan_features`` checkpoints
        (:meth:`~intent_decision.planning.shield.PredictionShield.clearances`).
        """
        logits = self._logits(table, intentions, plan)
        if deterministic:
            return int(np.argmax(logits))
        z = np.asarray(logits, dtype=np.float64)
        probs = np.exp(z - z.max())
        rng = rng if rng is not None else np.random.default_rng(0)
        return int(rng.choice(len(probs), p=probs / probs.sum()))


class ManeuverHold:
    """Holds a decision for ``period`` steps of an episode (``decision_period``).

    ``hold(episode, step, proposal)`` returns ``proposal`` when a decision is due (a new
    episode, the first step, or ``period`` steps since the last decision) and the held
    maneuver otherwise. Keyed by the episode and step *indices*, so a consumer that
    misses a message (a ROS node under load) still decides on the same steps.
    """

    def __init__(self, period: int) -> None:
        if int(period) < 1:
            raise ValueError(f"decision period must be >= 1, got {period}")
        self.period = int(period)
        self.reset()

    def reset(self) -> None:
        """Forget the held decision (the next call decides)."""
        self._episode: int | None = None
        self._step = 0  # step of the last decision
        self._action = 0

    def due(self, episode: int, step: int) -> bool:
        """Whether a decision is due at ``step`` of ``episode``."""
        return (
            self.period == 1
            or episode != self._episode
            or not self._step <= step < self._step + self.period
        )

    def hold(self, episode: int, step: int, proposal: int) -> int:
        """The maneuver to apply at ``step`` of ``episode``, given the policy's ``proposal``."""
        if self.due(episode, step):
            self._episode, self._step, self._action = episode, int(step), int(proposal)
        return self._action
