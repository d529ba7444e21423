"""The ``torch`` inference backend (:mod:`~.backends`): the TorchScript traces."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.models.networks import IntentModel
from intent_decision.models.traced import TracedGraphs, latest_sample


class TorchBackend:
    """The ``torch`` backend: the TorchScript traces of :class:`~.traced.TracedGraphs`."""

    name: ClassVar[str] = "torch"

    def __init__(self, model: IntentModel, state_matrix: StateMatrixConfig) -> None:
        self.model = model
        self.state_matrix = state_matrix
        self.graphs = TracedGraphs(model, model.config.n_svs, 1, state_matrix)

    def prepare(self, *graphs: str) -> None:
        self.graphs.prepare(*graphs)

    def refresh(self, state_matrix: StateMatrixConfig) -> None:
        """The traces share the parameters; only a new state matrix (baked into the
        ``decide`` graphs) needs new ones."""
        if state_matrix != self.state_matrix:
            self.graphs = TracedGraphs(self.model, self.model.config.n_svs, 1, state_matrix)
        self.state_matrix = state_matrix

    def predict(self, hist: np.ndarray, mask: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            p, _ref = self.graphs.predictor(torch.from_numpy(hist), torch.from_numpy(mask))
        return p.numpy().astype(np.float32, copy=False)

    def predict_and_decode(
        self, hist: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        h, m = torch.from_numpy(hist), torch.from_numpy(mask)
        with torch.inference_mode():
            p, ref = self.graphs.predictor(h, m)
            xy = self.graphs.decode_xy(p, ref, latest_sample(self.model.decoder, h, m))
        return (
            p.numpy().astype(np.float32, copy=False),
            xy.numpy().astype(np.float32, copy=False),
        )

    def decide(
        self, hist: np.ndarray, mask: np.ndarray, table: np.ndarray, decode: bool = False
    ) -> tuple[np.ndarray, ...]:
        args = (torch.from_numpy(hist), torch.from_numpy(mask), torch.from_numpy(table))
        with torch.inference_mode():
            graph = self.graphs.decide_and_decode if decode else self.graphs.decide
            p, logits, *xy = graph(*args)
        return (p.numpy(), logits[0].numpy(), *(x.numpy() for x in xy))

    def actor(self, state: np.ndarray, intentions: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self.graphs.actor(torch.from_numpy(state), torch.from_numpy(intentions)).numpy()
