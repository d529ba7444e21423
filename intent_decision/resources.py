"""Find the files the package ships (config, checkpoints, reference tables).

From a source checkout (``pip install -e .``) they are found in the repository; from a
``colcon build`` / ament install they are found in ``share/intent_decision/`` through the
ament index, so ``ros2 run intent_decision planner_node`` finds the shipped weights too.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "intent_decision"
SOURCE_ROOT = Path(__file__).resolve().parents[1]


def package_file(relative: str | Path) -> Path:
    """The shipped file ``relative`` (e.g. ``config/demo.yaml``).

    Looks in the source tree first, then in the ament share directory; returns the
    source-tree path (which may not exist) when neither has it, so callers can report it.
    """
    relative = Path(relative)
    candidate = SOURCE_ROOT / relative
    if candidate.exists():
        return candidate
    for share in _share_dirs():
        if (share / relative).exists():
            return share / relative
    return candidate


def _share_dirs() -> list[Path]:
    """``share/intent_decision`` of the ament prefixes, then of this Python's prefix.

    A plain ``pip install .`` puts the data files under ``sys.prefix/share`` without
    setting ``AMENT_PREFIX_PATH``; a colcon install is found through the ament index.
    """
    dirs = []
    if os.environ.get("AMENT_PREFIX_PATH"):
        try:
            from ament_index_python.packages import get_package_share_directory

            dirs.append(Path(get_package_share_directory(PACKAGE)))
        except (ImportError, LookupError, ValueError, OSError):
            pass
    dirs.append(Path(sys.prefix) / "share" / PACKAGE)
    return dirs


def default_checkpoint(scenario: str, method: str | None = None) -> Path:
    """The shipped checkpoint of ``method`` for ``scenario`` (None: the method the nodes
    run by default there, :func:`intent_decision.methods.shipped_checkpoint_method`).

    ``checkpoints/<scenario>/<method>.pt`` if present, else the lowest training seed of
    ``checkpoints/<scenario>/<method>_seed<K>.pt`` (the layout ``reproduce`` reads);
    ``.zip`` for the SB3 baselines. The returned path may not exist: callers report it.
    """
    if method is None:
        from intent_decision.methods import shipped_checkpoint_method

        method = shipped_checkpoint_method(scenario)
    suffix = ".zip" if method.startswith("sb3_") else ".pt"
    folder = package_file(Path("checkpoints") / scenario)
    plain = folder / f"{method}{suffix}"
    if plain.is_file() or not folder.is_dir():
        return plain
    seeded = []
    for path in folder.glob(f"{method}_seed*{suffix}"):
        tail = path.stem[len(method) + len("_seed") :]
        if tail.isdigit():
            seeded.append((int(tail), path))
    return min(seeded)[1] if seeded else plain
