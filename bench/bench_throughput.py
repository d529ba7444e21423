"""Training throughput: env steps/s of our joint learner vs SB3 PPO, same scenario, same run.

Both learners use Table I settings (2 envs in subprocesses, 1024 steps per env per
rollout, minibatch 64, 10 epochs, lr 5e-4) and train for the same number of steps
(default 4096 = 2 rollouts each); the wall time includes env start-up, collection and
updates. Prints both figures and ``ours / sb3`` (target >= 0.9), and our learner's
collection and update time per rollout (``--method ppo_ablation``: the same without the
predictor). The machine is shared:
run the two back to back (as here) and compare only within one invocation.

Usage: ``python bench/bench_throughput.py [--scenario straight_road] [--steps 4096]
[--method ours|ppo_ablation]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch


def ours_sps(
    scenario: str, steps: int, method: str, run_dir: Path, pred_max_svs: int = 256
) -> float:
    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.joint_ppo import JointPPO

    cfg = JointPPOConfig(
        scenario=scenario,
        method=method,
        total_timesteps=steps,
        progress_bar=False,
        checkpoint_every=0,
        pred_max_svs=pred_max_svs,
    )
    t0 = time.perf_counter()
    learner = JointPPO(cfg, run_dir, tensorboard=False)
    learner.train()
    sps = steps / (time.perf_counter() - t0)
    collect = [h["perf/collect_s"] for h in learner.history]
    update = [h["perf/update_s"] for h in learner.history]
    print(
        f"  {method} per {cfg.rollout_size}-step rollout: collect "
        + ", ".join(f"{c:.2f}" for c in collect)
        + " s; update "
        + ", ".join(f"{u:.2f}" for u in update)
        + " s"
    )
    return sps


def sb3_sps(scenario: str, steps: int) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from intent_decision.scenarios import make_env

    t0 = time.perf_counter()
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
    model.learn(total_timesteps=steps)
    venv.close()
    return steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="straight_road")
    parser.add_argument("--steps", type=int, default=4096)
    parser.add_argument("--method", default="ours", choices=("ours", "ppo_ablation"))
    parser.add_argument("--pred-max-svs", type=int, default=256, help="JointPPOConfig field")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        ours = ours_sps(
            args.scenario, args.steps, args.method, Path(tmp) / "ours", args.pred_max_svs
        )
    torch.set_num_threads(1)
    sb3 = sb3_sps(args.scenario, args.steps)
    print(f"{args.scenario}, {args.steps} steps each, 2 envs, torch threads 1")
    print(f"  ours ({args.method}, pred_max_svs {args.pred_max_svs}): {ours:8.1f} env steps/s")
    print(f"  SB3 PPO:           {sb3:8.1f} env steps/s")
    print(f"  ours / SB3 = {ours / sb3:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
