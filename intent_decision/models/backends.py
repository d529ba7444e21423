"""Inference backends: one protocol, run by :class:`~.agent.IntentAgent`.

An :class:`InferenceBackend` computes the model's inference paths on float32 numpy
arrays, for one ego with ``N`` SV rows:

* :meth:`~InferenceBackend.predict`: intentions ``(K, D)`` of K histories;
* :meth:`~InferenceBackend.decode`: their predicted world-frame future ``x, y``
  ``(K, H, 2)``;
* :meth:`~InferenceBackend.decide`: predictor and actor in one pass on a ``(1+N, 8)``
  vehicle table, ``(intentions (N, D), logits (5,))``, plus the decoded trajectories
  ``(N, H, 2)`` with ``decode``;
* :meth:`~InferenceBackend.actor`: maneuver logits ``(B, 5)`` of state matrices and
  intentions.

Backends, by name (:data:`BACKENDS`, the first is the default; :func:`make_backend`):

* ``numpy`` (:class:`NumpyBackend`): :class:`~.numpy_engine.NumpyEngine`, the inference
  paths in numpy with every input-independent linear map composed ahead of time (STFT
  and token embedding in one matrix, and so on). About 2.5x faster per decision than
  ``torch`` at 8 SVs (``bench/bench_decision.py``); agrees with it to float32 rounding,
  not bit for bit.
* ``torch`` (:class:`~.torch_backend.TorchBackend`): the TorchScript traces of the
  modules themselves (:class:`~.traced.TracedGraphs`, built once for ``N`` rows; they
  share the model's parameters, so new weights need no re-trace): the graphs that
  collect the training rollouts, so an agent with this backend replays a training
  rollout's decisions bit for bit.

A backend holds the model (shared, not copied) or, for ``numpy``, the fused weights of a
runtime file (no torch then), and the scenario's state-matrix normalisation;
:meth:`~InferenceBackend.refresh` follows new weights loaded into the model in place and
a new state-matrix config.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.models.config import BACKENDS, ModelConfig
from intent_decision.models.numpy_engine import NumpyEngine

if TYPE_CHECKING:
    from intent_decision.models.networks import IntentModel


class InferenceBackend(Protocol):
    """The inference paths of an :class:`~.networks.IntentModel` on float32 arrays."""

    #: The backend's name in :data:`BACKENDS`.
    name: ClassVar[str]

    def prepare(self, *graphs: str) -> None:
        """Build ahead of the first call what a call would build on first use (the named
        :attr:`~.traced.TracedGraphs.NAMES`, all without arguments)."""
        ...

    def refresh(self, state_matrix: StateMatrixConfig) -> None:
        """Follow the model's weights after an in-place load, and ``state_matrix``."""
        ...

    def predict(self, hist: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Intentions ``(K, D)`` of histories ``(K, H, 6)`` with masks ``(K, H)``, K > 0."""
        ...

    def predict_and_decode(
        self, hist: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` and the predicted world-frame future ``x, y`` over
        ``[t+1, t+H]`` ``(K, H, 2)``, in one pass of the predictor."""
        ...

    def decide(
        self, hist: np.ndarray, mask: np.ndarray, table: np.ndarray, decode: bool = False
    ) -> tuple[np.ndarray, ...]:
        """``(intentions (N, D), logits (5,))`` of one ego's SV histories ``(N, H, 6)``
        and vehicle table ``(1+N, 8)`` (padding rows' intentions zeroed for the actor),
        plus the decoded ``x, y`` ``(N, H, 2)`` with ``decode``: the same functions as
        :meth:`predict_and_decode` and :meth:`actor` in one pass."""
        ...

    def actor(self, state: np.ndarray, intentions: np.ndarray) -> np.ndarray:
        """Maneuver logits ``(B, 5)`` of states ``(B, 1+N, 7)`` and intentions
        ``(B, N, D)``."""
        ...


class NumpyBackend:
    """The ``numpy`` backend: :class:`~.numpy_engine.NumpyEngine` (fused weights)."""

    name: ClassVar[str] = "numpy"

    def __init__(self, engine: NumpyEngine, state_matrix: StateMatrixConfig) -> None:
        self.engine = engine
        self.state_matrix = state_matrix

    @classmethod
    def of_model(cls, model: IntentModel, state_matrix: StateMatrixConfig) -> NumpyBackend:
        """The backend of a torch model (re-fused when its weights change in place)."""
        return cls(NumpyEngine.from_model(model), state_matrix)

    def prepare(self, *graphs: str) -> None:
        """Nothing: the fused weights are built with the backend."""

    def refresh(self, state_matrix: StateMatrixConfig) -> None:
        self.engine.refresh()
        self.state_matrix = state_matrix

    def predict(self, hist: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return self.engine.predictor(hist, mask)[0]

    def predict_and_decode(
        self, hist: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        p, _ref, xy = self.engine.predict_and_decode(hist, mask)
        return p, xy

    def decide(
        self, hist: np.ndarray, mask: np.ndarray, table: np.ndarray, decode: bool = False
    ) -> tuple[np.ndarray, ...]:
        p, logits, *xy = self.engine.decide(hist, mask, table, self.state_matrix, decode)
        return (p, logits[0], *xy)

    def actor(self, state: np.ndarray, intentions: np.ndarray) -> np.ndarray:
        return self.engine.actor(state, intentions)


def make_backend(
    name: str,
    model: IntentModel | None,
    state_matrix: StateMatrixConfig,
    weights: Mapping[str, np.ndarray] | None = None,
    config: ModelConfig | None = None,
) -> InferenceBackend:
    """The backend ``name`` (one of :data:`BACKENDS`) of ``model``, or, without a model,
    of fused ``weights`` with their ``config`` (a runtime file: ``numpy`` only).

    :raises ValueError: an unknown name, or ``torch`` without a model.
    """
    if name not in BACKENDS:
        raise ValueError(f"unknown inference backend {name!r} (valid: {', '.join(BACKENDS)})")
    if model is None:
        if name != "numpy" or weights is None or config is None:
            raise ValueError(
                "runtime weights (.npz) run on the numpy backend; backend torch needs the "
                ".pt checkpoint"
            )
        return NumpyBackend(NumpyEngine(weights, config), state_matrix)
    if name == "numpy":
        return NumpyBackend.of_model(model, state_matrix)
    from intent_decision.models.torch_backend import TorchBackend

    return TorchBackend(model, state_matrix)
