"""The decision-latency benchmark's measurement loop (not its timings)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.models import IntentModel, ModelConfig
from intent_decision.models.agent import IntentAgent
from intent_decision.planning.pipeline import IntentAgentPolicy

ROOT = Path(__file__).resolve().parents[1]


def _bench(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _Spy(IntentAgentPolicy):
    """Records the mode of every decision."""

    def __init__(self, agent: IntentAgent) -> None:
        super().__init__(agent)
        self.modes: list[bool] = []

    def act(self, table: np.ndarray) -> int:
        self.modes.append(self.decode_at_inference)
        return super().act(table)


def test_bench_decision_warms_every_mode_then_alternates_blocks(capsys):
    bench = _bench("bench_decision")
    policies = {
        b: _Spy(
            IntentAgent(
                IntentModel(ModelConfig()),
                scenario="straight_road",
                state_matrix_config=StateMatrixConfig(),
                backend=b,
            )
        )
        for b in ("numpy", "torch")
    }
    tables = bench.synthetic_tables(2 * 10 + 4 * 5 + 3)  # 3 left over: not a whole round
    out = bench.measure(policies, tables, block=5, warmup=10)
    assert set(out) == {(b, d) for b in policies for d in (False, True)}
    assert all(len(v) == 10 and (v > 0).all() for v in out.values())
    A, B = False, True
    for policy in policies.values():  # numpy A B, torch A B; then forward, reverse
        assert policy.modes == [A] * 10 + [B] * 10 + [A] * 5 + [B] * 5 + [B] * 5 + [A] * 5
    assert bench.main(["--decisions", "50", "--split"]) == 0
    printed = capsys.readouterr().out
    assert "spectrum attention net" in printed and "whole decision (act)" in printed
    assert "numpy intentions only" in printed and "torch decode at inference" in printed
    assert "intentions only, torch / numpy: median x" in printed
    # the exported graph in onnxruntime, in the same run (a default backend when installed)
    assert "onnx  intentions only" in printed and "onnx  decode at inference" in printed
    assert "intentions only, onnx / numpy: median x" in printed
    with pytest.raises(SystemExit) as exc:
        bench.main(["--backends", "tensorrt"])
    assert exc.value.code == 2


def test_bench_decision_onnx_backend_takes_the_numpy_engines_maneuvers(tmp_path):
    import torch

    from intent_decision.models import save_checkpoint

    bench = _bench("bench_decision")
    torch.manual_seed(0)
    path = save_checkpoint(
        tmp_path / "bench.pt",
        IntentModel(ModelConfig()),
        scenario="straight_road",
        method="ours",
        state_matrix=StateMatrixConfig(),
    )
    onnx = bench.onnx_policy(path, tmp_path)
    ref = IntentAgentPolicy.from_checkpoint(path, None, "numpy")
    onnx.reset(0)
    ref.reset(0)
    for i, table in enumerate(bench.synthetic_tables(40)):
        onnx.decode_at_inference = ref.decode_at_inference = bool(i % 2)
        assert onnx.act(table) == ref.act(table)


@pytest.mark.parametrize(
    ("name", "flag", "count", "expected"),
    [
        ("bench_env_step", "--steps", "5", ("one env alone", "two envs at once")),
        ("bench_lookahead", "--decisions", "2", ("scenarios' road", "highway-env's own road")),
        (
            "bench_ops",
            "--calls",
            "20",
            ("TorchScript trace, per ATen add", "numpy mean as matmul"),
        ),
    ],
)
def test_bench_runs_and_rejects_bad_arguments(capsys, name, flag, count, expected):
    """A short run prints its sections; a zero count is refused (exit status 2)."""
    bench = _bench(name)
    assert bench.main([flag, count]) == 0
    out = capsys.readouterr().out
    assert all(text in out for text in expected), out
    with pytest.raises(SystemExit) as exc:
        bench.main([flag, "0"])
    assert exc.value.code == 2


def test_compare_metrics_script(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location(
        "compare_metrics", ROOT / "scripts" / "compare_metrics.py"
    )
    cmp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cmp)
    header = "global_step,time,charts/sps,losses/pred\n"
    a, b, c = (tmp_path / f"{n}.csv" for n in "abc")
    a.write_text(header + "256,1.5,170,0.01\n512,3.0,171,0.008\n")
    b.write_text(header + "256,9.9,20,0.01\n512,19.0,27,0.008\n")  # wall clock differs only
    c.write_text(header + "256,1.5,170,0.01\n512,3.0,171,0.009\n")
    assert cmp.main([str(a), str(b)]) == 0
    assert cmp.main([str(a), str(c)]) == 1
    assert "max |diff| 0.001" in capsys.readouterr().out
    assert cmp.main([str(a)]) == 2


def test_profile_collection_script_splits_the_step():
    spec = importlib.util.spec_from_file_location(
        "profile_collection", ROOT / "scripts" / "profile_collection.py"
    )
    prof = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(prof)
    per = prof.profile("collectors", 8)
    assert set(per) == {"env_step", "act_graph", "whole_step", "rest"}
    assert per["env_step"] > 0 and per["act_graph"] > 0
    assert per["whole_step"] >= per["env_step"] + per["act_graph"]


def test_bench_decision_pauses_before_each_timed_decision(capsys):
    bench = _bench("bench_decision")
    assert bench.main(["--decisions", "50", "--backends", "numpy", "--pause-ms", "0.5"]) == 0
    assert "asleep 0.5 ms before each" in capsys.readouterr().out
    assert (
        bench.main(["--decisions", "50", "--backends", "numpy", "--pause-ms", "0.5", "--busy"]) == 0
    )
    assert "spinning 0.5 ms before each" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        bench.main(["--pause-ms", "-1"])
    assert exc.value.code == 2


def test_bench_ros_latency_noop_layout_and_fused_stages():
    """The latency bench over real DDS, a few steps: the noop layout answers every state,
    and --stages reports each stage of the fused callback as timed in its process."""
    import os
    import re
    import subprocess
    import sys

    env = dict(os.environ, ROS_DOMAIN_ID="69", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, str(ROOT / "bench" / "bench_ros_latency.py"), "--steps", "30"]
    cmd += ["--repeats", "1", "--layout", "bare,fused,noop", "--stages"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    stages = re.search(r"fused callback stages in its process, medians: (.*)", out.stdout)
    assert stages is not None, out.stdout
    times = {k.strip(): v for k, v in re.findall(r"([a-z ]+?) ([0-9.]+) ms", stages.group(1))}
    assert set(times) == {"decode", "histories", "model", "answer", "to answer"}
    assert all(float(v) > 0 for v in times.values())
    parts = sum(float(times[s]) for s in ("decode", "histories", "model", "answer"))
    assert float(times["to answer"]) >= 0.9 * parts  # the stages lie within the callback
    assert re.search(r"layout noop, .*: median [0-9.]+ ms", out.stdout), out.stdout
    assert re.search(r"ratio to bare .*: noop median [0-9.]+x", out.stdout), out.stdout
