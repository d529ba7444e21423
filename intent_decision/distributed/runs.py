"""One training run: what it is (:class:`RunSpec`), where it stands on disk
(:func:`run_state`) and how it is trained (:func:`train_run`, the Python API of
``intent-decision train``, no command-line strings).

A run is **finished** when its run dir holds the final checkpoint (``final.pt``, SB3:
``final.zip``) and ``metrics.csv``; it is then never trained again. A run of ``ours`` or
``ppo_ablation`` whose dir holds ``checkpoints/latest.pt`` but no final checkpoint was
interrupted and **resumes** from that checkpoint exactly: weights, optimizers, counters,
every random generator and every env mid-episode continue from it, the ``metrics.csv``
rows logged after it are dropped and logged again, and the run ends as it would have
uninterrupted (:mod:`~intent_decision.learning.joint_ppo`). Any other partial run (an
SB3 baseline, which cannot resume, or a run stopped before its first checkpoint) starts
over: its training outputs are removed first. Each run's console output goes to
``<run_dir>/train.log`` (appended, one header line per attempt).
"""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from intent_decision.methods import JOINT, REGISTRY, SB3, TRAINED, get_method

#: Every method a run can train (:data:`~intent_decision.methods.REGISTRY`).
RUN_METHODS: tuple[str, ...] = TRAINED
#: What a run dir holds once training is done (besides the final checkpoint).
FINISHED_FILES: tuple[str, ...] = ("metrics.csv",)
#: Training outputs removed before a partial run that cannot resume starts over.
TRAINING_OUTPUTS: tuple[str, ...] = (
    "metrics.csv",
    "config.yaml",
    "tb",
    "checkpoints",
    "final.pt",
    "final.zip",
    "final.json",
)
LOG_NAME = "train.log"


@dataclass
class RunSpec:
    """One training run (and, for sweeps, the evaluation of its final checkpoint)."""

    method: str
    """A trained method of :data:`~intent_decision.methods.REGISTRY` (``ours``,
    ``ours_plan``, ``ppo_ablation``, ``sb3_dqn``, ``sb3_a2c``, ``sb3_ppo``)."""
    scenario: str
    """Scenario name (see :mod:`intent_decision.scenarios`)."""
    seed: int
    """Run seed (``intent-decision train --seed``)."""
    timesteps: int
    """Environment steps to train for (all envs together)."""
    run_dir: str
    """The run directory (absolute: Ray workers need not share the caller's cwd)."""
    config: dict[str, Any] = field(default_factory=dict)
    """Overrides: :class:`~intent_decision.learning.config.JointPPOConfig` fields for ours
    and the ablation (a field of the ``model`` section nested or by its dotted key,
    ``model.policy_hidden``), the SB3 algorithm's parameters for a baseline (over its section of
    ``config/baselines.yaml``)."""
    reward: dict[str, float] = field(default_factory=dict)
    """Training-only reward-weight overrides (``--reward``); empty: the scenario's."""
    config_file: str | None = None
    """A YAML of ``JointPPOConfig`` fields under ``config`` (ours and the ablation only)."""
    label: str = ""
    """Sweep point, e.g. ``ent_coef=0.01,w_col=-20`` (empty for the plan's runs)."""
    eval_episodes: int = 0
    """Evaluate the final checkpoint on this many episodes after training (0: not)."""
    eval_seed: int = 900000
    """First evaluation seed (sweeps: the validation seeds 900000..)."""
    eval_out: str | None = None
    """Where the evaluation report goes (JSON; its ``.metrics.csv`` beside it)."""

    @property
    def name(self) -> str:
        """``<scenario>/<method>_s<seed>[ <label>]``: how progress and reports name it."""
        base = f"{self.scenario}/{self.method}_s{self.seed}"
        return f"{base} {self.label}" if self.label else base

    @property
    def final_checkpoint(self) -> Path:
        """``<run_dir>/final.pt`` (SB3: ``final.zip``)."""
        return Path(self.run_dir) / f"final{REGISTRY[self.method].suffix}"

    @property
    def latest_checkpoint(self) -> Path:
        """``<run_dir>/checkpoints/latest.pt``: what an interrupted run resumes from."""
        return Path(self.run_dir) / "checkpoints" / "latest.pt"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def run_state(spec: RunSpec) -> str:
    """``finished``, ``resumable`` (ours / the ablation with a last checkpoint) or ``new``."""
    run_dir = Path(spec.run_dir)
    if spec.final_checkpoint.is_file() and all((run_dir / f).is_file() for f in FINISHED_FILES):
        if spec.eval_episodes <= 0 or (spec.eval_out and Path(spec.eval_out).is_file()):
            return "finished"
        return "resumable"  # trained, not yet evaluated
    if spec.method in JOINT and spec.latest_checkpoint.is_file():
        return "resumable"
    return "new"


def steps_done(spec: RunSpec) -> int:
    """The last ``global_step`` of the run's ``metrics.csv`` (0 if none yet)."""
    path = Path(spec.run_dir) / "metrics.csv"
    try:
        with path.open("rb") as fh:
            fh.seek(0, 2)
            fh.seek(max(0, fh.tell() - 4096))
            lines = fh.read().decode(errors="replace").strip().splitlines()
        return int(float(lines[-1].split(",", 1)[0])) if len(lines) > 1 else 0
    except (OSError, ValueError, IndexError):
        return 0


def joint_config(spec: RunSpec, progress: bool = False) -> Any:
    """The :class:`~intent_decision.learning.config.JointPPOConfig` of a run of ours or
    the ablation (``ValueError`` on an unknown field or value)."""
    from intent_decision.learning.config import deep_merge, load_config, nest_keys

    method = get_method(spec.method)
    run: dict[str, Any] = {
        "scenario": spec.scenario,
        "total_timesteps": int(spec.timesteps),
        "seed": int(spec.seed),
        "method": method.learner,
        "progress_bar": progress,
    }
    if spec.reward:
        run["reward"] = dict(spec.reward)
    # the method's fields, the run's over them, nested sections merged key by key
    overrides = deep_merge(nest_keys(method.config), nest_keys({**spec.config, **run}))
    return load_config(spec.config_file, overrides)


def sb3_config(spec: RunSpec) -> dict[str, Any]:
    """The parameters a baseline run passes over its YAML section."""
    params = dict(spec.config)
    if spec.reward:
        params["reward"] = dict(spec.reward)
    return params


def check_spec(spec: RunSpec) -> None:
    """Reject a run that could not start (one-line ``ValueError``), before any training."""
    from intent_decision.scenarios import get_scenario
    from intent_decision.scenarios.config import check_reward_overrides

    if spec.method not in RUN_METHODS:
        raise ValueError(f"unknown method {spec.method!r} (one of {', '.join(RUN_METHODS)})")
    get_scenario(spec.scenario)
    if int(spec.timesteps) < 1:
        raise ValueError(f"{spec.name}: timesteps must be >= 1, got {spec.timesteps}")
    check_reward_overrides(dict(spec.reward))
    if spec.method in JOINT:
        joint_config(spec)
        return
    if spec.config_file:
        raise ValueError(f"{spec.name}: a JointPPOConfig file does not apply to {spec.method}")
    import inspect

    from intent_decision.learning.baselines import HARNESS_KEYS, algorithm_class, load_method_params

    known = set(inspect.signature(algorithm_class(spec.method).__init__).parameters)
    known -= {"self", "policy", "env", "seed", "device", "verbose", "_init_setup_model"}
    known |= set(HARNESS_KEYS) | set(load_method_params(spec.method)) | {"reward"}
    unknown = sorted(set(spec.config) - known)
    if unknown:
        raise ValueError(f"{spec.name}: unknown {spec.method} parameter(s): {', '.join(unknown)}")


def _clear_training_outputs(run_dir: Path) -> None:
    for name in TRAINING_OUTPUTS:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


def train_run(spec: RunSpec, progress: bool = False) -> dict[str, Any]:
    """Train ``spec`` (resuming it if it was interrupted; nothing if finished), then
    evaluate it if the spec asks. Console output goes to ``<run_dir>/train.log``.

    :return: ``{"state": the state before, "resumed_from": env step or None,
        "wall_s", "final": path}``.
    """
    run_dir = Path(spec.run_dir)
    state = run_state(spec)
    started = time.perf_counter()
    resumed_from: int | None = None
    run_dir.mkdir(parents=True, exist_ok=True)
    with (
        (run_dir / LOG_NAME).open("a") as log,
        contextlib.redirect_stdout(log),
        contextlib.redirect_stderr(log),
    ):
        print(f"--- {time.strftime('%Y-%m-%dT%H:%M:%S')} {spec.name}: {state}", flush=True)
        if not spec.final_checkpoint.is_file() or state == "new":
            resumed_from = _train(spec, run_dir, progress)
        if spec.eval_episodes > 0 and spec.eval_out:
            evaluate_run(spec)
        print(f"--- done in {time.perf_counter() - started:.0f} s", flush=True)
    return {
        "state": state,
        "resumed_from": resumed_from,
        "wall_s": time.perf_counter() - started,
        "final": str(spec.final_checkpoint),
    }


def _train(spec: RunSpec, run_dir: Path, progress: bool) -> int | None:
    """Train (or resume) one run; the env step it resumed from, or None."""
    resume = spec.method in JOINT and spec.latest_checkpoint.is_file()
    if not resume:
        _clear_training_outputs(run_dir)
    if spec.method in SB3:
        from intent_decision.learning.baselines import train_baseline

        path = train_baseline(
            spec.method,
            spec.scenario,
            int(spec.timesteps),
            int(spec.seed),
            run_dir,
            config=sb3_config(spec),
            progress=progress,
        )
        print(f"saved {path}")
        return None
    from intent_decision.learning.joint_ppo import JointPPO
    from intent_decision.learning.teacher import warm_started

    # a method with a teacher: its student first (resumed after its last round)
    config = warm_started(
        joint_config(spec, progress), get_method(spec.method).teacher, run_dir, progress
    )
    learner = JointPPO(config, run_dir, resume=resume)
    resumed_from = learner.global_step if resume else None
    if resume:
        print(f"resumed from {spec.latest_checkpoint} at step {resumed_from}")
    path = learner.train()
    print(f"saved {path}")
    return resumed_from


def evaluate_run(spec: RunSpec) -> Path:
    """Evaluate the run's final checkpoint into ``spec.eval_out`` (and copy its
    ``metrics.csv`` beside it as ``<out stem>.metrics.csv``)."""
    from intent_decision.evaluation.evaluate import evaluate, write_report

    out = Path(str(spec.eval_out))
    out.parent.mkdir(parents=True, exist_ok=True)
    report = evaluate(
        spec.scenario,
        str(spec.final_checkpoint),
        episodes=int(spec.eval_episodes),
        seed=int(spec.eval_seed),
        progress=False,
        method=spec.method,
        out=out,
    )
    report["run"] = spec.to_dict()
    write_report(report, out)
    metrics = Path(spec.run_dir) / "metrics.csv"
    if metrics.is_file():
        shutil.copy2(metrics, out.with_suffix(".metrics.csv"))
    return out


def output_files(spec: RunSpec) -> dict[str, bytes]:
    """The files of a finished run the caller needs (absolute path -> bytes): the final
    checkpoint and its sidecar, ``metrics.csv``, ``config.yaml`` and the evaluation report.
    Sent back by each task, so that a cluster without a shared filesystem still leaves
    them on the caller's disk."""
    paths = [
        spec.final_checkpoint,
        spec.final_checkpoint.with_suffix(".json"),
        Path(spec.run_dir) / "metrics.csv",
        Path(spec.run_dir) / "config.yaml",
    ]
    if spec.eval_out:
        paths += [Path(spec.eval_out), Path(spec.eval_out).with_suffix(".metrics.csv")]
    return {str(p): p.read_bytes() for p in paths if p.is_file()}


def write_output_files(files: dict[str, bytes]) -> None:
    """Write the files a task sent back, where they are missing or differ."""
    for name, data in files.items():
        path = Path(name)
        if path.is_file() and path.read_bytes() == data:
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        tmp.write_bytes(data)
        tmp.replace(path)


def error_line(exc: BaseException) -> str:
    """The last line of an error's message (a Ray task error carries the traceback)."""
    text = str(exc).strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__
