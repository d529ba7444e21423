"""ONNX export of the decision graph: ``intent-decision export CKPT --out planner.onnx``.

The exported graph is one decision of the planner, the function
:meth:`~intent_decision.models.numpy_engine.NumpyEngine.decide` computes (and the traced
``decide`` / ``decide_and_decode`` graphs): gap filling and normalisation of the SV
histories, the STFT, the spectrum attention net, the state matrix of the vehicle table and
the actor, plus (by default) the trajectory decoder.

Inputs (shapes fixed at export: ``N`` = the checkpoint's ``n_svs``, ``H`` its horizon):

============  ==============  =====================================================
name          shape, type     meaning
============  ==============  =====================================================
``hist``      (N, H, 6) f32   SV histories ``x, y, vx, vy, sin ψ, cos ψ``, oldest first
``mask``      (N, H) bool     ``True`` where a history sample was observed
``table``     (1+N, 8) f32    vehicle table (ego first; padding rows presence 0)
============  ==============  =====================================================

Outputs: ``intentions`` (N, D) f32, ``logits`` (1, 5) f32 (the maneuver is their argmax,
in the action order of :mod:`intent_decision.scenarios`), and unless exported with
``decode=False`` ``trajectories`` (N, H, 2) f32, the decoded world-frame futures ``x, y``
over ``[t+1, t+H]``. The scenario's state-matrix normalisation is baked into the graph
(the checkpoint's, as in :class:`~intent_decision.models.agent.IntentAgent`).

Needs the ``onnx`` package (and ``onnxruntime`` to run or check the file); both are in
``requirements.txt``. :func:`export_onnx` checks the file with onnxruntime against the
numpy engine on random inputs before it returns.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from intent_decision.cli_args import Command, add_commands

#: Input and output names of the exported graph.
INPUT_NAMES: tuple[str, ...] = ("hist", "mask", "table")
OUTPUT_NAMES: tuple[str, ...] = ("intentions", "logits", "trajectories")
#: ONNX opset of the export.
OPSET = 17


def decision_module(model, state_matrix_config, decode: bool = True):
    """``nn.Module``: ``(hist, mask, table) -> (intentions, logits[, trajectories])``."""
    import torch
    from torch import nn

    from intent_decision.features.spectral import denormalize_future
    from intent_decision.features.state_matrix import state_matrix_torch
    from intent_decision.features.vehicle_table import PRESENCE
    from intent_decision.models.traced import latest_sample

    class DecisionGraph(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.predictor = model.predictor
            self.actor = model.actor
            self.decoder = model.decoder

        def forward(self, hist: torch.Tensor, mask: torch.Tensor, table: torch.Tensor):
            p, ref = self.predictor.from_history(hist, mask)
            state = state_matrix_torch(table, state_matrix_config)[None]
            present = table[1:, PRESENCE : PRESENCE + 1] > 0.5  # padding rows get P = 0
            logits = self.actor(state, torch.where(present, p, 0.0)[None])
            if not decode:
                return p, logits
            last = latest_sample(self.decoder, hist, mask)
            future = denormalize_future(self.decoder(p, last), ref, model.config.spectral)
            return p, logits, future[..., :2]

    return DecisionGraph().eval()


def _cummax_symbolic(g, x, dim):
    """ONNX for ``torch.cummax`` (which has no exporter; the gap filling of the histories
    uses it): ``values[..., i] = max_{j <= i} x[..., j]`` as a ReduceMax over a
    lower-triangular ``Where`` of the (static, here ``H``-long) last axis; ``indices``
    from ArgMax of the same (last index on ties)."""
    import torch
    from torch.onnx import symbolic_helper as sh

    dim = sh._get_const(dim, "i", "dim")
    sizes = sh._get_tensor_sizes(x)
    if sizes is None or dim not in (-1, len(sizes) - 1) or sizes[-1] is None:
        raise RuntimeError("ONNX export of cummax: only along a static last axis")
    n = int(sizes[-1])
    kind = sh._try_get_scalar_type(x)
    dtype = kind.dtype() if kind is not None else torch.float32
    lowest = torch.iinfo(dtype).min if not dtype.is_floating_point else float("-inf")
    below = g.op("Constant", value_t=torch.tril(torch.ones(n, n, dtype=torch.bool)))
    floor = g.op("Constant", value_t=torch.tensor(lowest, dtype=dtype))
    rows = g.op("Unsqueeze", x, g.op("Constant", value_t=torch.tensor([-2])))
    spread = g.op("Where", below, rows, floor)  # (..., i, j): x[..., j] for j <= i
    values = g.op("ReduceMax", spread, axes_i=[-1], keepdims_i=0)
    indices = g.op("ArgMax", spread, axis_i=-1, keepdims_i=0, select_last_index_i=1)
    return values, indices


def example_inputs(
    n_svs: int, horizon: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random but plausible ``(hist, mask, table)``: moving vehicles, gaps in the
    histories, one SV never observed and one padding row (for tests and the check)."""
    rng = np.random.default_rng(seed)
    N, H = n_svs, horizon
    t = np.arange(H, dtype=np.float32) * 0.2
    pos0 = rng.uniform(-60, 60, size=(N, 1, 2)).astype(np.float32)
    vel = rng.uniform(-25, 25, size=(N, 1, 2)).astype(np.float32)
    psi = np.arctan2(vel[..., 1], vel[..., 0])[..., None]
    hist = np.concatenate(
        [
            pos0 + vel * t[None, :, None],
            np.broadcast_to(vel, (N, H, 2)),
            np.broadcast_to(np.sin(psi), (N, H, 1)),
            np.broadcast_to(np.cos(psi), (N, H, 1)),
        ],
        axis=-1,
    ).astype(np.float32)
    mask = rng.random((N, H)) > 0.2
    mask[:, -1] = True
    table = np.zeros((1 + N, 8), dtype=np.float32)
    table[0] = [1, 0, 0, 0, 20, 0, 0, 1]
    for i in range(N):
        last = hist[i, -1]
        table[1 + i] = [1, i + 1, *last]
    if N >= 2:
        mask[N - 2] = False  # never observed: intention 0
        table[N] = 0.0  # padding row (no vehicle)
        hist[N - 1] = 0.0
        mask[N - 1] = False
    return hist, mask, table


def export_onnx(
    checkpoint: str | Path,
    out: str | Path,
    *,
    scenario: str | None = None,
    decode: bool = True,
    check: bool = True,
) -> Path:
    """Export ``checkpoint``'s decision graph to ``out`` (ONNX, opset :data:`OPSET`).

    :param checkpoint: an agent checkpoint (``.pt``); a relative path that does not exist
        is looked up among the shipped files (``checkpoints/<scenario>/ours_seed1.pt``).
    :param scenario: refuse a checkpoint of another scenario (default: any).
    :param decode: also output the decoded trajectories.
    :param check: run the file in onnxruntime on :func:`example_inputs` and compare with
        the numpy engine (:func:`check_onnx`); raises ``ValueError`` when they differ.
    :raises ImportError: without the ``onnx`` package.
    """
    from intent_decision.models.checkpoint import load_checkpoint

    checkpoint = Path(checkpoint)
    if not checkpoint.is_file() and not checkpoint.is_absolute():
        from intent_decision.resources import package_file

        checkpoint = package_file(checkpoint)  # e.g. checkpoints/<scenario>/ours_seed1.pt
    ckpt = load_checkpoint(checkpoint, scenario)
    return export_model(ckpt.model, ckpt.state_matrix, out, decode=decode, check=check)


def export_model(model, state_matrix_config, out: str | Path, *, decode=True, check=True):
    """:func:`export_onnx` of an in-memory :class:`~intent_decision.models.IntentModel`
    with the state-matrix normalisation ``state_matrix_config``."""
    import warnings

    import torch

    cfg = model.config
    if cfg.plan_features:  # the candidates' check runs on the road map, outside the graph
        raise ValueError(
            "ONNX export covers the paper's decision graph; a plan_features checkpoint "
            "also needs the candidates' check (PredictionShield.clearances) at each decision"
        )
    module = decision_module(model, state_matrix_config, decode)
    hist, mask, table = example_inputs(cfg.n_svs, cfg.horizon)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n_out = 3 if decode else 2
    torch.onnx.register_custom_op_symbolic("aten::cummax", _cummax_symbolic, OPSET)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            # shape checks (K == 0, ...) become constants: the graph has fixed shapes
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            torch.onnx.export(
                module,
                (torch.from_numpy(hist), torch.from_numpy(mask), torch.from_numpy(table)),
                str(out),
                input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES[:n_out]),
                opset_version=OPSET,
                dynamo=False,  # the TorchScript exporter: no onnxscript needed
            )
    finally:
        torch.onnx.unregister_custom_op_symbolic("aten::cummax", OPSET)
    if check:
        check_onnx(out, model, state_matrix_config, decode)
    return out


def run_onnx(path: str | Path, hist: np.ndarray, mask: np.ndarray, table: np.ndarray):
    """Outputs of the exported graph at ``path`` in onnxruntime (CPU), as numpy arrays."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    feeds = {
        "hist": np.ascontiguousarray(hist, dtype=np.float32),
        "mask": np.ascontiguousarray(mask, dtype=bool),
        "table": np.ascontiguousarray(table, dtype=np.float32),
    }
    return session.run(None, feeds)


def check_onnx(path: str | Path, model, state_matrix_config, decode: bool = True) -> None:
    """Compare the exported graph with the numpy engine on a few :func:`example_inputs`.

    :raises ValueError: a different maneuver, intentions / logits off by more than 1e-4 or
        trajectories (of the SVs with an observed sample) by more than 1e-3 m.
    """
    from intent_decision.models.numpy_engine import NumpyEngine

    engine = NumpyEngine.from_model(model)
    cfg = model.config
    for seed in range(4):
        hist, mask, table = example_inputs(cfg.n_svs, cfg.horizon, seed)
        want = engine.decide(hist, mask, table, state_matrix_config, decode=decode)
        got = run_onnx(path, hist, mask, table)
        if int(np.argmax(got[1][0])) != int(np.argmax(want[1][0])):
            raise ValueError(f"{path}: maneuver differs from the numpy engine (seed {seed})")
        seen = mask.any(-1)  # an SV never observed has no meaningful trajectory (the
        # numpy engine extrapolates its raw samples there with residual_cv, torch zeros)
        for name, a, b in zip(OUTPUT_NAMES, got, want):
            if name == "trajectories":
                a, b = a[seen], b[seen]
            if not np.allclose(a, b, rtol=1e-4, atol=1e-3 if name == "trajectories" else 1e-4):
                worst = float(np.max(np.abs(a - b)))
                raise ValueError(f"{path}: {name} differ from the numpy engine by {worst:.3g}")


# --------------------------------------------------------------------------- CLI


def export_runtime(checkpoint: str | Path, out: str | Path, scenario: str | None = None) -> Path:
    """Write the runtime weight file (``.npz``, :mod:`~intent_decision.models.runtime`) of
    a ``.pt`` checkpoint: the numpy engine's fused arrays with the checkpoint's configs,
    read by the inference nodes without torch; checked by deciding on
    :func:`example_inputs` with both and comparing (the same arrays: bit for bit)."""
    from intent_decision.models.agent import IntentAgent
    from intent_decision.models.checkpoint import load_checkpoint
    from intent_decision.models.runtime import runtime_weights, save_runtime

    w = runtime_weights(load_checkpoint(checkpoint, scenario))
    path = save_runtime(
        out,
        w.arrays,
        scenario=w.scenario,
        method=w.method,
        model_config=w.model_config,
        state_matrix=w.state_matrix,
        inference=w.inference,
        source=Path(checkpoint).name,
    )
    agents = [IntentAgent.load(p, scenario, "numpy") for p in (checkpoint, path)]
    hist, mask, table = example_inputs(w.model_config.n_svs, w.model_config.horizon)
    got = [a.runtime.decide(hist, mask, table, True) for a in agents]
    for name, a, b in zip(OUTPUT_NAMES, got[0], got[1], strict=True):
        if not np.array_equal(a, b):
            path.unlink()
            raise ValueError(f"{path}: {name} differ from the checkpoint's numpy engine")
    return path


def _cmd_export(args: argparse.Namespace) -> int:
    if Path(args.out).suffix == ".npz":
        out = export_runtime(args.checkpoint, args.out, args.scenario)
        print(f"wrote {out} (runtime weights: the numpy engine's, no torch needed to run them)")
        return 0
    try:
        import onnx  # noqa: F401
    except ImportError as exc:
        raise ValueError("ONNX export needs the onnx package: pip install onnx") from exc
    out = export_onnx(
        args.checkpoint,
        args.out,
        scenario=args.scenario,
        decode=not args.no_decode,
        check=not args.no_check,
    )
    outputs = ", ".join(OUTPUT_NAMES[: 2 if args.no_decode else 3])
    checked = "" if args.no_check else "; checked against the numpy engine in onnxruntime"
    print(f"wrote {out} (inputs {', '.join(INPUT_NAMES)} -> {outputs}{checked})")
    return 0


def register(subparsers) -> None:
    """The ``export`` sub-command."""
    add_commands(subparsers, EXPORT)


def _export_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="agent checkpoint (.pt)")
    p.add_argument(
        "--out", required=True, help="file to write: planner.onnx, or weights.npz (runtime)"
    )
    p.add_argument("--scenario", default=None, help="refuse a checkpoint of another scenario")
    p.add_argument("--no-decode", action="store_true", help="leave the decoded trajectories out")
    p.add_argument(
        "--no-check", action="store_true", help="skip the onnxruntime check against numpy"
    )


EXPORT = Command(
    "export",
    help="export a checkpoint to ONNX or to torch-free runtime weights (.npz)",
    description=(
        "Export an agent checkpoint (.pt). To OUT ending in .npz: the runtime weights "
        "the nodes run without torch (the numpy engine's fused arrays, the configs and "
        "a CRC-32; checked to decide bit for bit as the checkpoint). Otherwise to ONNX, "
        "the decision graph: inputs hist (N, H, 6), mask (N, H) bool, table (1+N, 8); "
        "outputs intentions (N, D), logits (1, 5) and the decoded trajectories (N, H, 2)."
    ),
    arguments=_export_arguments,
    run=_cmd_export,
)
