"""The package builds with colcon as an ament_python package and runs the ros2-run way."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _tracked_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return [line for line in out.stdout.splitlines() if line and (ROOT / line).is_file()]


def test_package_xml_declares_ament_python_and_deps():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.attrib["format"] == "3"
    assert root.findtext("name") == "intent_decision"
    assert root.find("export").findtext("build_type") == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "sensor_msgs", "std_msgs", "std_srvs", "visualization_msgs"} <= deps


def test_setup_cfg_puts_scripts_under_lib_package():
    text = (ROOT / "setup.cfg").read_text()
    assert "script_dir=$base/lib/intent_decision" in text
    assert "install_scripts=$base/lib/intent_decision" in text
    assert (ROOT / "resource" / "intent_decision").is_file()


@pytest.mark.skipif(shutil.which("colcon", path=str(BIN)) is None, reason="colcon not installed")
def test_colcon_build_and_ros2_run_lookup(tmp_path):
    src = tmp_path / "ws" / "src" / "intent_decision"
    for rel in _tracked_files():
        if rel.startswith(("checkpoints/", "results/")):
            continue  # large artefacts are not needed to build
        dst = src / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, dst)
    ws = tmp_path / "ws"
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ['PATH']}")
    colcon = str(BIN / "colcon")

    listed = subprocess.run(
        [colcon, "list", "--base-paths", "src"], cwd=ws, env=env, capture_output=True, text=True
    )
    assert listed.returncode == 0, listed.stderr
    assert "intent_decision" in listed.stdout and "(ros.ament_python)" in listed.stdout

    built = subprocess.run(
        [colcon, "build", "--base-paths", "src"], cwd=ws, env=env, capture_output=True, text=True
    )
    assert built.returncode == 0, built.stdout + built.stderr
    prefix = ws / "install" / "intent_decision"
    assert (prefix / "share/ament_index/resource_index/packages/intent_decision").is_file()
    assert (prefix / "share/intent_decision/package.xml").is_file()
    assert list((prefix / "share/intent_decision/config").glob("*.yaml"))

    # Find the executable the way `ros2 run intent_decision <exe>` does: ament index prefix.
    env["AMENT_PREFIX_PATH"] = str(prefix)
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = str(site)
    lookup = subprocess.run(
        [
            sys.executable,
            "-c",
            "from ament_index_python.packages import get_package_prefix;"
            "print(get_package_prefix('intent_decision'))",
        ],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert lookup.returncode == 0, lookup.stderr
    exe_dir = Path(lookup.stdout.strip()) / "lib" / "intent_decision"
    for name in ("sim_bridge_node", "predictor_node", "planner_node", "trainer_node"):
        assert (exe_dir / name).is_file(), name
    ran = subprocess.run(
        [str(exe_dir / "intent-decision"), "--help"],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert ran.returncode == 0, ran.stderr
    assert "usage: intent-decision" in ran.stdout
    where = subprocess.run(
        [sys.executable, "-c", "import intent_decision; print(intent_decision.__file__)"],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert str(site) in where.stdout, "the installed copy, not the source tree, was imported"


def test_setup_splits_requirements_into_runtime_and_train():
    """``pip install .`` is the inference runtime (no torch, highway-env, SB3, Ray or
    plotting), ``.[train]`` the full kit; together they are requirements.txt, line for
    line (the one place the pins are written)."""
    import setuptools

    captured: dict = {}
    real = setuptools.setup
    setuptools.setup = lambda **kw: captured.update(kw)
    try:
        exec(
            compile((ROOT / "setup.py").read_text(), "setup.py", "exec"),
            {"__file__": str(ROOT / "setup.py"), "__name__": "setup"},
        )
    finally:
        setuptools.setup = real
    runtime = [r for r in captured["install_requires"] if r != "setuptools"]
    extras = captured["extras_require"]
    names = {r.split("=")[0].split(">")[0].split("[")[0] for r in runtime}
    assert not names & {
        "torch",
        "highway-env",
        "gymnasium",
        "stable-baselines3",
        "ray",
        "matplotlib",
    }
    assert {"numpy", "pyyaml", "scipy"} <= names
    assert "torch==2.13.0" in extras["train"] and all(
        r.startswith("ros-jazzy-") for r in extras["ros"]
    )
    lines = [
        ln.strip()
        for ln in (ROOT / "requirements.txt").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    ]
    assert sorted(runtime + extras["ros"] + extras["train"]) == sorted(lines)
