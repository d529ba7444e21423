"""Release readiness: Gymnasium ids on import, shipped baselines, version, packaging files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import intent_decision

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (this venv's Python) outside the source tree."""
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# --------------------------------------------------------------------------- env ids


def test_env_steps_match_the_scenario_configs():
    from intent_decision.scenarios import SCENARIOS

    from_configs = {
        name: round(cfg.duration * cfg.policy_frequency) for name, cfg in SCENARIOS.items()
    }
    assert from_configs == intent_decision.ENV_STEPS


def test_import_registers_the_four_ids_in_a_fresh_interpreter(tmp_path):
    code = f"""
import json, sys
import intent_decision
heavy = sorted(m for m in ("highway_env", "torch", "rclpy") if m in sys.modules)
import gymnasium as gym
out = {{"heavy": heavy, "envs": {{}}}}
for name in {sorted(intent_decision.ENV_STEPS)!r}:
    env = gym.make(f"intent_decision/{{name}}-v0")
    obs, info = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(1)
    out["envs"][name] = [env.spec.max_episode_steps, list(obs.shape), "outcome" in info]
    env.close()
print(json.dumps(out))
"""
    ran = _python(code, tmp_path)
    assert ran.returncode == 0, ran.stderr[-3000:]
    out = json.loads(ran.stdout.strip().splitlines()[-1])
    assert out["heavy"] == [], "import intent_decision must not import these"
    assert out["envs"] == {
        name: [steps, [9, 8], True] for name, steps in intent_decision.ENV_STEPS.items()
    }


def test_module_colon_id_form_needs_no_import(tmp_path):
    """Gymnasium 1.x has no entry-point plugins: ``module:id`` imports the package."""
    code = """
import gymnasium as gym
env = gym.make("intent_decision:intent_decision/roundabout-v0")
print(env.spec.id, env.spec.max_episode_steps)
"""
    ran = _python(code, tmp_path)
    assert ran.returncode == 0, ran.stderr[-3000:]
    assert ran.stdout.split()[-2:] == ["intent_decision/roundabout-v0", "125"]


def test_time_limit_truncates_with_the_timeout_outcome():
    import gymnasium as gym

    env = gym.make("intent_decision/intersection_v0-v0", duration=1.0, max_episode_steps=5)
    env.reset(seed=0)
    steps, info, truncated, terminated = 0, {}, False, False
    while not (terminated or truncated):
        _obs, _r, terminated, truncated, info = env.step(1)
        steps += 1
    env.close()
    if truncated:  # the env's own time limit and gymnasium's agree on the step
        assert steps == 5
        assert info["outcome"] == "timeout"


# --------------------------------------------------------------------------- baselines


def test_shipped_baseline_acts_on_the_wrapped_env():
    import gymnasium as gym
    import numpy as np

    from intent_decision.learning.baselines import SB3Policy, load_baseline

    class KeepTable(gym.ObservationWrapper):
        def observation(self, observation):
            self.table = observation
            return observation

    path = ROOT / "checkpoints" / "straight_road" / "sb3_ppo_seed1.zip"
    model, wrap_env = load_baseline(path)
    raw = KeepTable(gym.make("intent_decision/straight_road-v0"))
    env = wrap_env(raw)
    assert env.observation_space.shape == (9, 7)
    reference = SB3Policy.from_checkpoint(path, "straight_road")
    obs, _ = env.reset(seed=7)
    for _ in range(5):
        assert obs.shape == (9, 7) and np.all(np.abs(obs) <= 1.0)
        assert raw.table.shape == (9, 8)
        action, _ = model.predict(obs, deterministic=True)
        # the action the evaluation harness's policy takes on the env's own vehicle table
        assert int(action) == reference.act(raw.table)
        obs, _reward, terminated, truncated, _info = env.step(int(action))
        if terminated or truncated:
            break
    env.close()


def test_baseline_loader_finds_shipped_files_and_refuses_mismatches(tmp_path, monkeypatch):
    import gymnasium as gym

    from intent_decision.learning.baselines import BaselineCheckpointMismatchError, load_baseline

    monkeypatch.chdir(tmp_path)  # relative path: looked up among the shipped files
    model, wrap_env = load_baseline("checkpoints/roundabout/sb3_dqn_seed1.zip")
    env = wrap_env()  # a new intent_decision/roundabout-v0
    assert env.spec.id == "intent_decision/roundabout-v0"
    assert env.observation_space.shape == model.observation_space.shape == (9, 7)
    env.close()
    with pytest.raises(BaselineCheckpointMismatchError):
        load_baseline("checkpoints/roundabout/sb3_dqn_seed1.zip", scenario="straight_road")
    with pytest.raises(BaselineCheckpointMismatchError):
        wrap_env(gym.make("CartPole-v1"))
    with pytest.raises(FileNotFoundError):
        load_baseline("checkpoints/roundabout/nope.zip")


def _python_blocks(markdown: Path) -> list[str]:
    blocks, current = [], None
    for line in markdown.read_text().splitlines():
        if current is None and line.strip() == "```python":
            current = []
        elif current is not None and line.strip() == "```":
            blocks.append("\n".join(current))
            current = None
        elif current is not None:
            current.append(line)
    return blocks


def test_usage_doc_examples_run(tmp_path):
    blocks = _python_blocks(ROOT / "docs" / "usage.md")
    assert any("load_baseline" in b for b in blocks)
    for block in blocks:
        ran = _python(block, tmp_path)
        assert ran.returncode == 0, block + "\n" + ran.stderr[-3000:]


# --------------------------------------------------------------------------- install recipe

#: requirement -> the apt-backed rosdep key package.xml lists for it (None: pip-only). A new
#: line in requirements.txt must be classified here (and in package.xml / docs/install.md).
ROSDEP_KEYS: dict[str, str | None] = {
    "torch": None,
    "highway-env": None,
    "gymnasium": None,
    "stable-baselines3": None,
    "rosbags": None,
    "mcap": None,
    "lanelet2": None,
    "tensorboard": None,
    "onnx": None,
    "onnxruntime": None,
    "ray": None,
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "matplotlib": "python3-matplotlib",
    "imageio": "python3-imageio",
    "tqdm": "python3-tqdm",
    "pyyaml": "python3-yaml",
}


def _requirement_lines(path: Path) -> list[str]:
    return [
        line.strip()
        for line in path.read_text().splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]


def _name(requirement: str) -> str:
    import re

    return re.split(r"[\[<>=!~; ]", requirement, maxsplit=1)[0].lower()


def test_requirements_ros_is_requirements_without_ros_wheels():
    full = _requirement_lines(ROOT / "requirements.txt")
    ros = _requirement_lines(ROOT / "requirements-ros.txt")
    assert any(line.startswith("ros-jazzy-") for line in full)
    assert ros == [line for line in full if not line.startswith("ros-jazzy-")], (
        "requirements-ros.txt is generated: regenerate it with the command in its header"
    )


def _package_xml():
    import xml.etree.ElementTree as ET

    return ET.parse(ROOT / "package.xml").getroot()


def test_package_xml_lists_the_rosdep_keys_and_the_doc_the_pip_only_rest():
    names = {_name(line) for line in _requirement_lines(ROOT / "requirements-ros.txt")}
    assert names == set(ROSDEP_KEYS), "classify each requirement in ROSDEP_KEYS"
    deps = {e.text for e in _package_xml().findall("exec_depend")}
    keys = {key for key in ROSDEP_KEYS.values() if key}
    assert keys <= deps
    assert not {d for d in deps if d.startswith("python3-")} - keys, "unclassified key"
    doc = (ROOT / "docs" / "install.md").read_text()
    for name, key in ROSDEP_KEYS.items():
        assert f"`{key or name}`" in doc, name


def test_install_doc_recipe():
    import re

    doc = (ROOT / "docs" / "install.md").read_text()
    for step in (
        "~/ws/src/intent_decision",
        "rosdep install --from-paths src -y --ignore-src",
        "python3 -m venv --system-site-packages venv",
        "pip install -r src/intent_decision/requirements-ros.txt",
        "colcon build",
        "source install/setup.bash",
        "ros2 run intent_decision predictor_node --ros-args",
        "--params-file install/intent_decision/share/intent_decision/config/predictor.yaml",
    ):
        assert step in doc, step
    assert (ROOT / "config" / "predictor.yaml").is_file()
    torch_pin = next(
        line for line in _requirement_lines(ROOT / "requirements.txt") if _name(line) == "torch"
    )
    assert f"pip install {torch_pin} --index-url" in doc, "torch line != requirements.txt pin"
    hosts = set(re.findall(r"https?://([^/\s)]+)", doc))
    assert hosts <= {"download.pytorch.org"}, hosts


# --------------------------------------------------------------------------- release hygiene


def _setup_kwargs(monkeypatch) -> dict:
    """The keyword arguments setup.py passes to ``setuptools.setup`` (nothing is built)."""
    import runpy

    import setuptools

    captured: dict = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: captured.update(kwargs))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    return captured


def test_one_version_everywhere(monkeypatch):
    assert _package_xml().findtext("version") == intent_decision.__version__
    assert _setup_kwargs(monkeypatch)["version"] == intent_decision.__version__


def test_license_is_apache_2_everywhere(monkeypatch):
    text = (ROOT / "LICENSE").read_text()
    assert text.lstrip().startswith("Apache License")
    assert "Version 2.0, January 2004" in text and "END OF TERMS AND CONDITIONS" in text
    assert "APPENDIX: How to apply the Apache License to your work." in text
    assert _package_xml().findtext("license") == "Apache-2.0"
    kwargs = _setup_kwargs(monkeypatch)
    assert kwargs["license"] == "Apache-2.0"
    import yaml

    assert yaml.safe_load((ROOT / "CITATION.cff").read_text())["license"] == "Apache-2.0"


@pytest.mark.parametrize("how", ["console_script", "python_m"])
def test_version_flag(tmp_path, how):
    exe = Path(sys.executable).parent / "intent-decision"
    if how == "console_script" and not exe.is_file():
        pytest.skip(f"{exe} not installed (pip install -e .)")
    cmd = [str(exe)] if how == "console_script" else [sys.executable, "-m", "intent_decision"]
    ran = subprocess.run(
        [*cmd, "--version"], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.strip() == f"intent-decision {intent_decision.__version__}"


def test_python_m_runs_the_cli(tmp_path):
    ran = subprocess.run(
        [sys.executable, "-m", "intent_decision", "--help"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.startswith("usage: intent-decision") and "--version" in ran.stdout


def test_citation_names_the_paper_and_its_authors():
    import re

    import yaml

    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["message"]
    paper = cff["preferred-citation"]
    assert paper["title"] == (
        "Integrated Intention Prediction and Decision-Making with Spectrum Attention Net "
        "and Proximal Policy Optimization"
    )
    names = [f"{a['given-names']} {a['family-names']}" for a in paper["authors"]]
    assert names[0] == "Xiao Zhou"
    tex = ROOT.parent / "shared" / "paper" / "spectrum_attention_ppo.tex"
    if not tex.is_file():
        pytest.skip("the paper source is not next to this checkout")
    match = re.search(r"\\author\{([^\\]+)", tex.read_text())
    assert match is not None
    from_tex = [n.strip() for n in re.split(r",\s*(?:and\s+)?|\s+and\s+", match.group(1))]
    assert names == [n for n in from_tex if n]


def test_rviz_config_matches_the_contracts_and_is_installed(monkeypatch):
    import yaml

    from intent_decision.ros import contracts

    rviz = yaml.safe_load((ROOT / "config" / "intent_decision.rviz").read_text())
    manager = rviz["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == contracts.WORLD_FRAME == "world"
    displays = {d["Class"]: d for d in manager["Displays"]}
    markers = displays["rviz_default_plugins/MarkerArray"]
    assert markers["Topic"]["Value"] == contracts.TOPIC_TRAJECTORIES and markers["Enabled"]
    assert markers["Namespaces"] == {"predicted": True, "vehicles": True}
    maneuver = displays["rviz_default_plugins/Marker"]
    assert maneuver["Topic"]["Value"] == contracts.TOPIC_MANEUVER_MARKER and maneuver["Enabled"]
    assert maneuver["Namespaces"] == {"maneuver": True}
    assert displays["rviz_default_plugins/Image"]["Topic"]["Value"] == contracts.TOPIC_FRAMES
    installed = dict(_setup_kwargs(monkeypatch)["data_files"])
    assert "config/intent_decision.rviz" in installed["share/intent_decision/config"]
    assert "LICENSE" in installed["share/intent_decision"]


# --------------------------------------------------------------------------- ONNX export


def _onnx_vs_engine_on_an_episode(path, model, sm_config, scenario, steps, decode, seed=0):
    """Drive ``scenario`` with the ONNX graph's maneuvers; at each step compare with the
    numpy engine's decision on the same inputs. Returns the maneuvers taken."""
    import numpy as np

    from intent_decision.export import run_onnx
    from intent_decision.features.trajectory_buffer import TrajectoryBuffer
    from intent_decision.models.numpy_engine import NumpyEngine
    from intent_decision.scenarios import make_env

    engine = NumpyEngine.from_model(model)
    env = make_env(scenario)
    table, _ = env.reset(seed=seed)
    buffer = TrajectoryBuffer(model.config.horizon)
    actions = []
    for _ in range(steps):
        buffer.push(table)
        hist, mask = buffer.sv_histories(table)
        got = run_onnx(path, hist, mask, table)
        want = engine.decide(hist, mask, table, sm_config, decode=decode)
        assert len(got) == len(want) == (3 if decode else 2)
        action = int(np.argmax(got[1][0]))
        assert action == int(np.argmax(want[1][0]))
        np.testing.assert_allclose(got[0], want[0], rtol=1e-4, atol=1e-4)  # intentions
        np.testing.assert_allclose(got[1], want[1], rtol=1e-4, atol=1e-4)  # logits
        if decode:  # x, y [m] of the SVs with an observed sample (see check_onnx)
            seen = mask.any(-1)
            np.testing.assert_allclose(got[2][seen], want[2][seen], rtol=1e-4, atol=1e-3)
        actions.append(action)
        table, _r, terminated, truncated, _info = env.step(action)
        if terminated or truncated:
            table, _ = env.reset(seed=seed + 1)
            buffer.reset()
    env.close()
    return actions


@pytest.mark.parametrize(
    ("scenario", "method", "decode"),
    [("intersection_v0", "ours", True), ("roundabout", "ppo_ablation", False)],
)
def test_onnx_export_matches_the_numpy_engine(tmp_path, scenario, method, decode):
    pytest.importorskip("onnxruntime")
    from intent_decision.export import export_onnx
    from intent_decision.models.checkpoint import load_checkpoint
    from intent_decision.resources import default_checkpoint

    ckpt_path = default_checkpoint(scenario, method)
    out = export_onnx(ckpt_path, tmp_path / "planner.onnx", scenario=scenario, decode=decode)
    ckpt = load_checkpoint(ckpt_path, scenario)
    actions = _onnx_vs_engine_on_an_episode(
        out, ckpt.model, ckpt.state_matrix, scenario, steps=40, decode=decode
    )
    assert len(set(actions)) >= 2, "the episode exercised a single maneuver only"


def test_onnx_export_of_a_residual_cv_model(tmp_path):
    pytest.importorskip("onnxruntime")
    import torch

    from intent_decision.export import export_model
    from intent_decision.models.networks import IntentModel, ModelConfig
    from intent_decision.scenarios import get_scenario

    torch.manual_seed(0)
    model = IntentModel(ModelConfig(residual_cv=True))
    with torch.no_grad():  # a non-zero residual, so the decoder's own output counts too
        model.decoder.mlp[2].weight.normal_(std=0.05)
    sm = get_scenario("straight_road").state_matrix
    out = export_model(model, sm, tmp_path / "cv.onnx")  # checks against numpy itself
    _onnx_vs_engine_on_an_episode(out, model, sm, "straight_road", steps=12, decode=True)


def test_export_cli(tmp_path):
    pytest.importorskip("onnxruntime")
    exe = Path(sys.executable).parent / "intent-decision"
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "intent_decision"]
    ckpt = ROOT / "checkpoints" / "straight_road" / "ours_seed1.pt"
    ran = subprocess.run(
        [*cmd, "export", str(ckpt), "--out", str(tmp_path / "planner.onnx")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ran.returncode == 0, ran.stderr[-3000:]
    assert "checked against the numpy engine" in ran.stdout
    import onnx

    graph = onnx.load(str(tmp_path / "planner.onnx")).graph
    assert [i.name for i in graph.input] == ["hist", "mask", "table"]
    assert [o.name for o in graph.output] == ["intentions", "logits", "trajectories"]
    dims = [[d.dim_value for d in i.type.tensor_type.shape.dim] for i in graph.input]
    assert dims == [[8, 16, 6], [8, 16], [9, 8]]
    bad = subprocess.run(
        [*cmd, "export", str(ckpt), "--out", str(tmp_path / "x.onnx"), "--scenario", "roundabout"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_every_guarantee_names_a_test_that_exists():
    """docs/ros.md's Guarantees table: each row names tests of this suite that exist."""
    import re

    doc = (ROOT / "docs" / "ros.md").read_text()
    table = doc.split("## Guarantees", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "`test_" in line]
    assert len(rows) >= 8
    for row in rows:
        module = None
        for ref in re.findall(r"`((?:test_\w+\.py)?::?\w*)`", row.split("|")[-2]):
            if ".py::" in ref:
                module, name = ref.split("::")
            else:
                name = ref.lstrip(":")
            assert module is not None, row
            source = (ROOT / "test" / module).read_text()
            assert f"def {name}(" in source, f"{module}::{name}"
