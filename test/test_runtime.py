"""Runtime weight files (models/runtime.py): the numpy engine's arrays without torch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from episodes import drive

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.export import export_runtime
from intent_decision.models.agent import IntentAgent
from intent_decision.models.runtime import CheckpointMismatchError, load_runtime
from intent_decision.planning.pipeline import IntentAgentPolicy

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / "checkpoints" / "roundabout" / "ours_seed1.pt"
PLAN = ROOT / "checkpoints" / "intersection_v1" / "ours_plan_seed1.pt"


@pytest.fixture(scope="module")
def runtime(tmp_path_factory) -> Path:
    return export_runtime(CKPT, tmp_path_factory.mktemp("rt") / "ours.npz")


def test_runtime_weights_decide_as_their_checkpoint(runtime, tmp_path):
    """The same maneuvers in a whole episode from the .npz as from the .pt, with the
    shield too, and for a plan_features checkpoint (ours_plan)."""
    w = load_runtime(runtime, "roundabout")
    assert w.source == CKPT.name and w.model_config.n_svs == 8 and len(w.crc32) == 8
    for spec in (str(runtime), f"shield:{runtime}"):
        got = drive(load_policy(spec, "roundabout"), "roundabout", 900000)
        want = drive(
            load_policy(spec.replace(str(runtime), str(CKPT)), "roundabout"), "roundabout", 900000
        )
        assert got == want and len(got) > 10
    plan_rt = export_runtime(PLAN, tmp_path / "plan.npz")
    runs = [IntentAgentPolicy(IntentAgent.load(p)) for p in (plan_rt, PLAN)]
    assert drive(runs[0], "intersection_v1", 900001) == drive(runs[1], "intersection_v1", 900001)


def test_damaged_or_foreign_runtime_files_are_refused(runtime, tmp_path):
    with pytest.raises(CheckpointMismatchError, match="not 'intersection_v0'"):
        load_runtime(runtime, "intersection_v0")
    data = bytearray(runtime.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte in the middle of the arrays
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(CheckpointMismatchError):
        load_runtime(bad)
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(CheckpointMismatchError, match="not a readable runtime file"):
        load_runtime(tmp_path / "text.npz")
    with pytest.raises(FileNotFoundError):
        load_runtime(tmp_path / "missing.npz")
    torch_agent = IntentAgent.load(CKPT)
    with pytest.raises(CheckpointMismatchError, match="load it instead"):
        torch_agent.read(runtime)  # a .npz for an agent running a .pt


def test_runtime_agent_reloads_a_checkpoint_or_runtime_file(runtime):
    """A runtime agent takes new weights from a .npz or a .pt (fused on reading), in place;
    a checkpoint of another config is refused."""
    agent = IntentAgent.load(runtime)
    crc = agent.weights_crc32()
    agent.reload(CKPT)
    assert agent.weights_crc32() == crc  # the same weights, fused from the .pt
    agent.reload(ROOT / "checkpoints" / "roundabout" / "ours_seed2.pt")
    assert agent.weights_crc32() != crc
    agent.reload(runtime)
    assert agent.weights_crc32() == crc
    with pytest.raises(CheckpointMismatchError, match="model config differs"):
        agent.reload(ROOT / "checkpoints" / "roundabout" / "ours_plan_seed1.pt")


def test_runtime_agent_runs_without_torch_or_highway_env(runtime):
    """In a fresh interpreter where importing torch or highway-env fails, a runtime agent
    loads and decides through the decision pipeline."""
    code = f"""
import sys
sys.modules["torch"] = None
sys.modules["highway_env"] = None
import numpy as np
from intent_decision.models.agent import IntentAgent
from intent_decision.planning.pipeline import DecisionPipeline
agent = IntentAgent.load({str(runtime)!r}, "roundabout")
pipe = DecisionPipeline(agent)
table = np.zeros((9, 8), np.float32)
table[:3, 0], table[:3, 1], table[:3, 4], table[:3, 7] = 1, [0, 1, 2], 5.0, 1.0
actions = [pipe.step(table, 0, t).action for t in range(5)]
print(actions, agent.weights_crc32())
"""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip().endswith(load_runtime(runtime).crc32)


@pytest.mark.parametrize("node", ["predictor_node", "planner_node", "decision_node"])
def test_inference_nodes_import_neither_torch_nor_highway_env(node):
    """Importing an inference node (what ``ros2 run`` does before it loads anything)
    brings in neither torch nor highway-env: on runtime weights they are never needed."""
    code = (
        f"import sys, intent_decision.ros.{node}; "
        "print(sorted(m for m in ('torch', 'highway_env') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]"
