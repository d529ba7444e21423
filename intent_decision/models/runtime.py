"""Runtime weight files: what an inference node needs of a checkpoint, without torch.

A runtime file (``.npz``, numpy's own archive, read with ``allow_pickle=False``) holds the
numpy engine's fused arrays (:func:`~.fusion.fuse`) and one JSON record with everything
saved beside them: the format, the scenario and method, the model and state-matrix
configs, the inference settings, the source checkpoint and a CRC-32 of the arrays. The
numpy engine decides from it exactly as from the checkpoint it was made from (the same
arrays). ``intent-decision export CKPT --out weights.npz`` writes one; the nodes load
either kind (``checkpoint:=...pt`` needs torch, ``...npz`` does not).
"""

from __future__ import annotations

import dataclasses
import json
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.models.config import ModelConfig

FORMAT = "intent_decision/runtime-v1"
SUFFIX = ".npz"
_META = "__meta__"  # the archive entry holding the JSON record (utf-8 bytes)


class CheckpointMismatchError(ValueError):
    """A checkpoint or runtime file that does not fit the requested scenario or shapes, or
    is not readable as one (one-line message)."""


@dataclass
class RuntimeWeights:
    """A loaded runtime file (see the module docstring)."""

    arrays: dict[str, np.ndarray]
    scenario: str
    method: str
    model_config: ModelConfig
    state_matrix: StateMatrixConfig
    inference: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    """The checkpoint the arrays were fused from."""
    crc32: str = ""
    """CRC-32 of the arrays (:func:`arrays_crc32`), as 8 hex digits."""
    path: Path | None = None


def arrays_crc32(arrays: Mapping[str, np.ndarray]) -> str:
    """CRC-32 over the arrays' names, dtypes, shapes and bytes, in name order."""
    crc = 0
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        crc = zlib.crc32(f"{name}:{a.dtype.str}:{a.shape};".encode(), crc)
        crc = zlib.crc32(a.tobytes(), crc)
    return f"{crc:08x}"


def check_fits(path: Path, saved: str, scenario: str | None, config: ModelConfig) -> None:
    """Refuse weights of another scenario, or of another number of SVs than the scenario's.

    :raises CheckpointMismatchError: with one line naming both.
    """
    from intent_decision.scenarios import checkpoint_scenarios, get_scenario

    if scenario is not None and saved not in checkpoint_scenarios(scenario):
        raise CheckpointMismatchError(
            f"{path}: checkpoint was trained on scenario {saved!r}, not {scenario!r}"
        )

    try:
        n_svs = int(get_scenario(scenario or saved).n_svs)
    except (KeyError, ValueError):
        return  # a scenario this package does not know: nothing to compare with
    if n_svs != config.n_svs:
        raise CheckpointMismatchError(
            f"{path}: checkpoint expects {config.n_svs} SVs, scenario {scenario or saved!r} "
            f"has {n_svs}"
        )


def runtime_weights(ckpt: Any) -> RuntimeWeights:
    """The runtime weights of a loaded checkpoint (:class:`~.checkpoint.Checkpoint`), in
    memory: its fused arrays (torch: :func:`~.fusion.fuse`) with its configs."""
    from intent_decision.models.fusion import fuse

    arrays = fuse(ckpt.model)
    return RuntimeWeights(
        arrays=arrays,
        scenario=ckpt.scenario,
        method=ckpt.method,
        model_config=ckpt.model_config,
        state_matrix=ckpt.state_matrix,
        inference={k: v for k, v in ckpt.inference.items() if k != "backend"},
        source=Path(ckpt.path).name if ckpt.path else "",
        crc32=arrays_crc32(arrays),
        path=ckpt.path,
    )


def save_runtime(
    path: str | Path,
    arrays: Mapping[str, np.ndarray],
    *,
    scenario: str,
    method: str,
    model_config: ModelConfig,
    state_matrix: StateMatrixConfig,
    inference: Mapping[str, Any] | None = None,
    source: str = "",
) -> Path:
    """Write a runtime file atomically (temp file + rename); returns its path."""
    path = Path(path)
    if path.suffix != SUFFIX:
        raise ValueError(f"a runtime weight file ends with {SUFFIX}, got {path.name}")
    meta = {
        "format": FORMAT,
        "scenario": str(scenario),
        "method": str(method),
        "model_config": model_config.to_dict(),
        "state_matrix": dataclasses.asdict(state_matrix),
        "inference": dict(inference or {}),
        "source": str(source),
        "crc32": arrays_crc32(arrays),
    }
    if _META in arrays:
        raise ValueError(f"an array may not be named {_META}")
    record = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **{_META: record}, **{k: np.asarray(v) for k, v in arrays.items()})
    tmp.replace(path)
    return path


def load_runtime(path: str | Path, scenario: str | None = None) -> RuntimeWeights:
    """Load a runtime file, checking its checksum and (if given) its scenario.

    :raises FileNotFoundError: if ``path`` does not exist.
    :raises CheckpointMismatchError: not a runtime file of this project (or damaged: the
        arrays do not match their checksum), another scenario, another number of SVs.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"runtime weights not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(arrays.pop(_META).tobytes().decode())
    except Exception as exc:  # not an archive, no record, a truncated file
        raise CheckpointMismatchError(f"{path}: not a readable runtime file ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointMismatchError(f"{path}: not an intent_decision runtime file ({FORMAT})")
    crc = arrays_crc32(arrays)
    if crc != meta.get("crc32"):
        raise CheckpointMismatchError(
            f"{path}: damaged: the arrays' CRC-32 is {crc}, the file says {meta.get('crc32')}"
        )
    try:
        config = ModelConfig.from_dict(meta["model_config"])
        state_matrix = StateMatrixConfig(**meta.get("state_matrix", {}))
    except (TypeError, KeyError, ValueError) as exc:
        raise CheckpointMismatchError(f"{path}: unreadable configs ({exc})") from exc
    check_fits(path, meta["scenario"], scenario, config)
    return RuntimeWeights(
        arrays=arrays,
        scenario=meta["scenario"],
        method=meta.get("method", "ours"),
        model_config=config,
        state_matrix=state_matrix,
        inference=dict(meta.get("inference", {})),
        source=str(meta.get("source", "")),
        crc32=crc,
        path=path,
    )
