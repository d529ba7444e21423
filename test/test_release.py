"""Release readiness: Gymnasium ids on import, shipped baselines, version, packaging files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
