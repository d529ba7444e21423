"""Training on Ray: a two-run plan's wall time as Ray tasks against the same runs started
directly, and the ``ray`` env layout's training throughput beside ``collectors``.

1. **Plan**: two runs of ours (Table I settings, ``--steps`` env steps each, seeds 1 and
   2, ``--scenario``). *Direct*: both started at once as two local processes calling
   :func:`~intent_decision.distributed.runs.train_run` (the concurrency a 2-core machine
   gives, and what the shell queue did); *Ray*:
   :func:`~intent_decision.distributed.executor.execute_runs` with a local Ray of
   ``--cpus`` CPUs (one per run), Ray's start and shutdown included. Fresh run dirs for
   each; ``--rounds`` rounds, the order alternating (direct, ray, ray, direct, ...) so
   that a drifting background load falls on both. Prints the wall times, ``ray /
   direct`` per round and over all (target <= 1.10) and whether both ways ended with
   the same weights.
2. **Env layouts**: one run of ours per layout (``collectors``, then ``ray`` with a
   local Ray started beforehand, not timed), ``--layout-steps`` env steps each: env
   steps/s over the whole run and each rollout's collection and update time.

Usage: ``python bench/bench_ray.py [--scenario straight_road] [--steps 8192] [--rounds 2]
[--layout-steps 4096] [--cpus 2] [--out results/bench/ray.txt] [--note TEXT]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path

from intent_decision.distributed.runs import RunSpec, train_run

#: Settings of every run (Table I, as a plan run of ours): no periodic checkpoints but the
#: resume point, no progress bar.
RUN_CONFIG = {"checkpoint_every": 0}


def plan_specs(root: Path, scenario: str, steps: int) -> list[RunSpec]:
    """The two runs of the plan, in fresh dirs under ``root``."""
    return [
        RunSpec(
            "ours",
            scenario,
            seed,
            steps,
            str((root / scenario / f"ours_s{seed}").resolve()),
            config=dict(RUN_CONFIG),
        )
        for seed in (1, 2)
    ]


def direct_wall(specs: list[RunSpec]) -> float:
    """Wall time of the runs started at once as local processes (spawned: fresh
    interpreters, as Ray's workers are)."""
    ctx = mp.get_context("spawn")
    t0 = time.perf_counter()
    procs = [ctx.Process(target=train_run, args=(spec,)) for spec in specs]
    for p in procs:
        p.start()
    for p in procs:
        p.join()
    wall = time.perf_counter() - t0
    if any(p.exitcode != 0 for p in procs):
        raise RuntimeError("a direct run failed (see its train.log)")
    return wall


def ray_wall(specs: list[RunSpec], cpus: int) -> float:
    """Wall time of the runs as Ray tasks on a local Ray of ``cpus`` CPUs, its start and
    shutdown included."""
    from intent_decision.distributed.executor import ClusterOptions, execute_runs

    t0 = time.perf_counter()
    reports = execute_runs(specs, ClusterOptions(num_cpus=cpus), progress=False)
    wall = time.perf_counter() - t0
    if any(r.status != "done" for r in reports):
        raise RuntimeError(f"a Ray run did not finish: {[r.error for r in reports]}")
    return wall


def same_weights(a: list[RunSpec], b: list[RunSpec]) -> bool:
    """Whether the runs of ``a`` and ``b`` ended with the same weights, run by run."""
    import torch

    for x, y in zip(a, b, strict=True):
        wx = torch.load(x.final_checkpoint, map_location="cpu", weights_only=False)["state_dict"]
        wy = torch.load(y.final_checkpoint, map_location="cpu", weights_only=False)["state_dict"]
        if wx.keys() != wy.keys() or any(not torch.equal(wx[k], wy[k]) for k in wx):
            return False
    return True


def layout_run(scenario: str, steps: int, layout: str, run_dir: Path) -> dict[str, object]:
    """One run of ours in ``layout``: env steps/s and the per-rollout times."""
    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.joint_ppo import JointPPO

    cfg = JointPPOConfig(
        scenario=scenario,
        total_timesteps=steps,
        seed=1,
        progress_bar=False,
        checkpoint_every=0,
        env_layout=layout,
    )
    t0 = time.perf_counter()
    learner = JointPPO(cfg, run_dir, tensorboard=False)
    learner.train()
    wall = time.perf_counter() - t0
    return {
        "sps": steps / wall,
        "collect": [h["perf/collect_s"] for h in learner.history],
        "update": [h["perf/update_s"] for h in learner.history],
    }


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])

    def count(flag: str, default: int, help: str) -> None:  # a whole number of something
        p.add_argument(flag, type=int, default=default, help=help)

    p.add_argument("--scenario", default="straight_road")
    count("--steps", 8192, "env steps per plan run (default 8192)")
    count("--layout-steps", 4096, "env steps per env-layout run (default 4096)")
    count("--cpus", 2, "CPUs of the local Ray (default 2)")
    count("--rounds", 2, "plan rounds, the order alternating (default 2: direct, ray, ray, direct)")
    p.add_argument("--out", default=None, help="also write the output here")
    p.add_argument("--note", default="", help="a line about the machine (e.g. shared)")
    args = p.parse_args(argv)
    if min(args.steps, args.layout_steps, args.cpus, args.rounds) < 1:
        p.error("--steps, --layout-steps, --cpus and --rounds must be >= 1")
    return args


def _plan_rounds(args: argparse.Namespace, root: Path, say) -> None:
    """The plan's two runs directly and as Ray tasks, ``--rounds`` times (ABBA)."""
    say(f"plan: 2 runs of ours, {args.scenario}, {args.steps} env steps each")
    walls: dict[str, list[float]] = {"direct": [], "ray": []}
    for k in range(args.rounds):
        order = ("direct", "ray") if k % 2 == 0 else ("ray", "direct")  # ABBA: drift
        specs = {}
        for how in order:
            specs[how] = plan_specs(root / f"{how}{k}", args.scenario, args.steps)
            if how == "direct":
                walls[how].append(direct_wall(specs[how]))
            else:
                walls[how].append(ray_wall(specs[how], args.cpus))
        same = "yes" if same_weights(specs["direct"], specs["ray"]) else "no"
        d, r = walls["direct"][-1], walls["ray"][-1]
        say(
            f"  round {k + 1} ({' then '.join(order)}): direct (2 local processes at once) "
            f"{d:.1f} s; ray (local Ray, {args.cpus} CPUs, 1 per run, its start "
            f"included) {r:.1f} s; ray / direct = {r / d:.3f}; same final weights: {same}"
        )
    ratio = sum(walls["ray"]) / sum(walls["direct"])
    say(f"  ray / direct over {args.rounds} round(s) = {ratio:.3f} (target <= 1.10)")


def _env_layouts(args: argparse.Namespace, root: Path, say) -> None:
    """One run in the ``collectors`` env layout and one in ``ray``."""
    from intent_decision.distributed.executor import ClusterOptions, start_ray

    steps = args.layout_steps
    say(f"env layouts: one run of ours each, {args.scenario}, {steps} env steps")
    results = {"collectors": layout_run(args.scenario, steps, "collectors", root / "c")}
    import ray

    started = start_ray(ClusterOptions(num_cpus=args.cpus))
    try:
        results["ray"] = layout_run(args.scenario, steps, "ray", root / "r")
    finally:
        if started:
            ray.shutdown()
    for layout, r in results.items():
        collect = ", ".join(f"{c:.2f}" for c in r["collect"])
        update = ", ".join(f"{u:.2f}" for u in r["update"])
        say(
            f"  {layout:10s} {r['sps']:6.1f} env steps/s; per rollout: collect {collect} s;"
            f" update {update} s"
        )
    c, r = results["collectors"], results["ray"]
    say(f"  ray / collectors = {r['sps'] / c['sps']:.3f} (whole runs)")
    ratio = sum(c["collect"]) / max(sum(r["collect"]), 1e-9)
    say(f"  collection: collectors / ray time = {ratio:.3f}")


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    lines: list[str] = []

    def say(text: str) -> None:
        print(text, flush=True)
        lines.append(text)

    nice = os.nice(0)
    argv0 = [*(["nice", "-n", str(nice)] if nice else []), os.path.relpath(sys.executable)]
    command = " ".join(shlex.quote(x) for x in [*argv0, *sys.argv] if x)
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    say(f"# {time.strftime('%Y-%m-%dT%H:%M:%S%z')} load: {load}")
    say(f"# command: {command}")
    say(f"# hardware: 2 vCPU x86 VM ({os.cpu_count()} cores seen, {platform.machine()})")
    if args.note:
        say(f"# {args.note}")
    with tempfile.TemporaryDirectory() as tmp:
        _plan_rounds(args, Path(tmp), say)
        _env_layouts(args, Path(tmp), say)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
