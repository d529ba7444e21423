"""ament_python package definition for intent_decision (also pip-installable)."""

import os
import re
from glob import glob

from setuptools import find_packages, setup

package_name = "intent_decision"


def version() -> str:
    """``__version__`` of intent_decision/__init__.py, the one place the version is written
    (package.xml repeats it; test/test_release.py checks they agree)."""
    with open(
        os.path.join(os.path.dirname(os.path.abspath(__file__)), package_name, "__init__.py")
    ) as f:
        match = re.search(r'^__version__ = "([^"]+)"', f.read(), re.MULTILINE)
    if match is None:
        raise RuntimeError(f"no __version__ in {package_name}/__init__.py")
    return match.group(1)


def requirements() -> tuple[list[str], dict[str, list[str]]]:
    """``install_requires`` and ``extras_require`` from requirements.txt, the one place the
    pins are written: its lines above ``# [train]`` are the runtime (the ``ros-jazzy-*``
    wheels in the ``ros`` extra: a ROS install brings rclpy itself), the lines below the
    ``train`` extra."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "requirements.txt")
    runtime: list[str] = []
    extras: dict[str, list[str]] = {"ros": [], "train": []}
    section = runtime
    with open(path) as f:
        for raw in f:
            line = raw.strip()
            if line == "# [train]":
                section = extras["train"]
            elif line and not line.startswith("#"):
                (extras["ros"] if line.startswith("ros-jazzy-") else section).append(line)
    return runtime, extras


INSTALL_REQUIRES, EXTRAS_REQUIRE = requirements()


def tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing ``folder`` recursively under share/<package>/."""
    entries = []
    for root, _dirs, files in os.walk(folder):
        if files:
            dest = os.path.join("share", package_name, root)
            entries.append((dest, [os.path.join(root, f) for f in sorted(files)]))
    return entries


setup(
    name=package_name,
    version=version(),
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml", "LICENSE"]),
        (
            "share/" + package_name + "/config",
            sorted(glob("config/*.yaml") + glob("config/*.rviz")),
        ),
        ("share/" + package_name + "/msg_docs", glob("msg_docs/*.md")),
        ("share/" + package_name + "/results", glob("results/paper_table2.csv")),
        *tree("checkpoints"),
    ],
    package_data={package_name: ["py.typed", "maps/data/*.osm"]},
    install_requires=["setuptools", *INSTALL_REQUIRES],
    extras_require=EXTRAS_REQUIRE,
    zip_safe=True,
    maintainer="intent_decision maintainers",
    maintainer_email="maintainers@users.noreply.github.com",
    description="Intention prediction (spectrum attention net) and PPO decisions, ROS 2.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "intent-decision = intent_decision.cli:main",
            "sim_bridge_node = intent_decision.ros.sim_bridge_node:main",
            "predictor_node = intent_decision.ros.predictor_node:main",
            "planner_node = intent_decision.ros.planner_node:main",
            "decision_node = intent_decision.ros.decision_node:main",
            "trainer_node = intent_decision.ros.trainer_node:main",
        ],
    },
)
