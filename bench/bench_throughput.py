"""Training throughput: env steps/s of our joint learner vs SB3 PPO, same scenario, same run.

Both learners use Table I settings (2 envs, 1024 steps per env per rollout, minibatch
64, 10 epochs, lr 5e-4; ours in its ``env_layout``, ``--env-layout``) and train for
the same number of steps (default 4096 = 2 rollouts each); the wall time includes env
start-up, collection and updates. The process's one-time import costs (highway-env,
torch's optimizer machinery) are paid before either is timed (:func:`warm_process`),
so the order of the two does not favour the second. Prints both figures and
``ours / sb3`` (target >= 0.9), over the whole runs and per rollout (start-up excluded:
SB3's env processes take ~2 s to start, ours ~0.1 s, so the whole-run ratio of a short
run flatters ours; a long run approaches the per-rollout one), and the time per
2048-step rollout of both (ours split into collection and update;
``--method ppo_ablation``: the same learner without the predictor). SB3 PPO runs in two
configurations (``--sb3``): SB3's own defaults, and the Table II baseline exactly as this
repository trains it. The machine is shared: run them back to back (as here) and compare
only within one invocation.

Usage: ``python bench/bench_throughput.py [--scenario straight_road] [--steps 4096]
[--method ours|ppo_ablation] [--repeats N] [--sb3 default table2]
[--env-layout collectors ray]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from intent_decision.learning.config import ENV_LAYOUTS


def ours_sps(
    scenario: str,
    steps: int,
    method: str,
    run_dir: Path,
    pred_max_svs: int = 256,
    env_layout: str = "collectors",
) -> tuple[float, list[float]]:
    """Env steps/s of our learner over the whole run, and each rollout's collection +
    update time [s]."""
    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.joint_ppo import JointPPO

    cfg = JointPPOConfig(
        scenario=scenario,
        method=method,
        total_timesteps=steps,
        progress_bar=False,
        checkpoint_every=0,
        pred_max_svs=pred_max_svs,
        env_layout=env_layout,
    )
    t0 = time.perf_counter()
    learner = JointPPO(cfg, run_dir, tensorboard=False)
    learner.train()
    sps = steps / (time.perf_counter() - t0)
    collect = [h["perf/collect_s"] for h in learner.history]
    update = [h["perf/update_s"] for h in learner.history]
    print(
        f"  ours ({method}, {env_layout}) per {cfg.rollout_size}-step rollout: collect "
        + ", ".join(f"{c:.2f}" for c in collect)
        + " s; update "
        + ", ".join(f"{u:.2f}" for u in update)
        + " s"
    )
    return sps, [c + u for c, u in zip(collect, update, strict=True)]


def warm_process(scenario: str) -> None:
    """One-time costs of the Python process, paid before either learner is timed: the
    scenario's modules (highway-env) and torch's lazily imported optimizer machinery
    (``torch._dynamo``, ~1 s on the first optimizer of a process)."""
    import stable_baselines3  # noqa: F401

    from intent_decision.scenarios import make_env

    make_env(scenario).close()
    layer = torch.nn.Linear(2, 2)
    layer(torch.zeros(1, 2)).sum().backward()
    torch.optim.Adam(layer.parameters()).step()


SB3_VARIANTS = {
    "default": "SB3 PPO (SB3 defaults: MLP 64x64 on the raw table, SubprocVecEnv)",
    "table2": "SB3 PPO (Table II baseline: config/baselines.yaml, MLP 256x256 on S_t, DummyVecEnv)",
}


def sb3_sps(scenario: str, steps: int, variant: str = "default") -> tuple[float, list[float]]:
    """Env steps/s of SB3 PPO over the whole run, and each rollout's collection + update
    time [s].

    :param variant: ``default``: SB3's own defaults (MLP 64x64 on the flattened vehicle
        table, envs in subprocesses); ``table2``: the Table II baseline exactly as
        ``intent-decision train --method sb3_ppo`` builds it (``config/baselines.yaml``:
        MLP 256x256 on the state matrix, DummyVecEnv). Both with Table I's settings.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from intent_decision.learning.baselines import build_model, load_method_params
    from intent_decision.scenarios import make_env

    t0 = time.perf_counter()
    if variant == "table2":
        model = build_model("sb3_ppo", scenario, 1, load_method_params("sb3_ppo"))
        venv = model.get_env()
    else:
        venv = make_vec_env(
            lambda: make_env(scenario), n_envs=2, seed=1_000_000, vec_env_cls=SubprocVecEnv
        )
        model = PPO(
            "MlpPolicy",
            venv,
            learning_rate=5e-4,
            n_steps=1024,
            batch_size=64,
            n_epochs=10,
            gamma=0.99,
            ent_coef=0.0,
            vf_coef=0.5,
            device="cpu",
            seed=0,
            verbose=0,
        )

    class RolloutTimes(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.marks: list[float] = []

        def _on_rollout_start(self) -> None:
            self.marks.append(time.perf_counter())

        def _on_training_end(self) -> None:
            self.marks.append(time.perf_counter())

        def _on_step(self) -> bool:
            return True

    times = RolloutTimes()
    model.learn(total_timesteps=steps, callback=times)
    sps = steps / (time.perf_counter() - t0)
    venv.close()
    # rollout k's collection + update = from its start to the next rollout's start
    per = [b - a for a, b in zip(times.marks, times.marks[1:], strict=False)]
    print(
        f"  SB3 PPO ({variant}) per 2048-step rollout (collect + update): "
        + ", ".join(f"{p:.2f}" for p in per)
        + " s"
    )
    return sps, per


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="straight_road")
    parser.add_argument("--steps", type=int, default=4096)
    parser.add_argument("--method", default="ours", choices=("ours", "ppo_ablation"))
    parser.add_argument("--pred-max-svs", type=int, default=256, help="JointPPOConfig field")
    parser.add_argument(
        "--env-layout",
        nargs="+",
        default=["collectors"],
        choices=ENV_LAYOUTS,
        help="JointPPOConfig.env_layout of ours; several: each in every round",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="alternate ours / SB3 this many times; the ratio of each round and their median",
    )
    parser.add_argument(
        "--sb3",
        nargs="+",
        default=["default", "table2"],
        choices=sorted(SB3_VARIANTS),
        help="SB3 PPO configurations to compare with: "
        + "; ".join(f"{k}: {v}" for k, v in SB3_VARIANTS.items()),
    )
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    torch.set_num_threads(1)
    warm_process(args.scenario)
    ratios: dict[str, list[float]] = {}  # "layout / sb3 variant" -> per round
    steady: dict[str, list[float]] = {}
    for rep in range(args.repeats):
        print(f"round {rep + 1}: {args.scenario}, {args.steps} steps each, 2 envs, torch threads 1")
        ours_runs = {}
        for layout in args.env_layout:
            with tempfile.TemporaryDirectory() as tmp:
                ours_runs[layout] = ours_sps(
                    args.scenario,
                    args.steps,
                    args.method,
                    Path(tmp) / "ours",
                    args.pred_max_svs,
                    layout,
                )
            print(
                f"  ours ({args.method}, pred_max_svs {args.pred_max_svs}, {layout}): "
                f"{ours_runs[layout][0]:8.1f} env steps/s"
            )
        for variant in args.sb3:
            torch.set_num_threads(1)
            sb3, sb3_per = sb3_sps(args.scenario, args.steps, variant)
            print(f"  SB3 PPO ({variant}): {sb3:8.1f} env steps/s")
            for layout, (ours, ours_per) in ours_runs.items():
                key = f"{layout} / {variant}"
                ratios.setdefault(key, []).append(ours / sb3)
                # without the start-up (env processes, tracing): what a long run approaches
                steady.setdefault(key, []).append(float(np.mean(sb3_per) / np.mean(ours_per)))
                print(f"  ours ({layout}) / SB3 ({variant}) = {ours / sb3:.2f} (whole runs)")
                print(
                    f"  ours ({layout}) / SB3 ({variant}) = {steady[key][-1]:.2f} "
                    "(per rollout, start-up excluded)",
                    flush=True,
                )
    if args.repeats > 1:
        for key in ratios:
            for name, values in (("whole runs", ratios[key]), ("per rollout", steady[key])):
                listed = ", ".join(f"{r:.2f}" for r in values)
                print(
                    f"ours / SB3 ({key}, {name}) over {args.repeats} rounds: {listed}; "
                    f"median {np.median(values):.2f}"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
