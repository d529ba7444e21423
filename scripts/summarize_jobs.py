"""Write results/training_runs.md from a jobs log (``<runs>/jobs.log``, which
``intent-decision reproduce`` appends a start and an end line per run to; the shipped
runs' log, ``runs/logs/jobs.log``, was written by the shell queue of version 0.2.0).

One row per finished training run: method, scenario, seed, budget, wall time and the
exact command. Usage: ``python scripts/summarize_jobs.py [runs/logs/jobs.log] [out.md]``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

END = re.compile(
    r"end rc=(?P<rc>\d+) (?P<method>\S+) (?P<scenario>\S+) s(?P<seed>\d+) (?P<steps>\d+) "
    r"wall_s=(?P<wall>\d+)"
)


def main(log: str = "runs/logs/jobs.log", out: str = "results/training_runs.md") -> None:
    rows = []
    for line in Path(log).read_text().splitlines():
        m = END.search(line)
        if m and m["rc"] == "0":
            rows.append(m.groupdict())
    rows.sort(key=lambda r: (r["scenario"], r["method"], int(r["seed"])))
    lines = [
        "# Training runs behind results/table2.md",
        "",
        "Each run: `intent-decision train --method M --scenario S --timesteps N --seed K` "
        "(a shell queue of version 0.2.0, since replaced by `intent-decision reproduce` on "
        "Ray, two runs at a time on a 2 vCPU x86 VM, so wall times include sharing the CPU). "
        "A2C/PPO and our learner round the budget up to whole rollouts of 2048 steps.",
        "",
        "Seeds 1-2 of `ours` and `sb3_ppo` and seed 1 of the others were trained first; "
        "seed 3 of `ours` and `sb3_ppo` with the same code (commit 81f3d22, version 0.0.2, "
        "before the pipelined collector and the threaded predictor update of 0.0.3; the VM "
        "also ran other work and the runs were paused with SIGSTOP for a few minutes "
        "of quiet benchmarks, so their wall times are upper bounds); seeds 2-3 of "
        "`ppo_ablation` with version 0.0.3 (the code of commit 7c52190). Version 0.0.4 "
        "made the learner faster (the predictor's update in a subprocess, other tensor "
        "layouts for the attention, actions sampled inside the traced graph), "
        "0.0.5 steps the first training env in the learner's process (`env_layout: "
        "hybrid`, one batched act per step), and 0.0.6 splits the envs between "
        "per-core collector processes that run their own inference (`env_layout: "
        "collectors`) and draws the action-sampling uniforms once per rollout: the same "
        "algorithm, but other float rounding and random draws, so a rerun with the current "
        "code gives other numbers; "
        "`results/experiments/README.md` compares such reruns (ours, seed 1, all four "
        "scenarios) with their Table II checkpoints.",
        "",
        "| scenario | method | seed | env steps | wall time [min] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['method']} | {r['seed']} | {int(r['steps']):,} | "
            f"{int(r['wall']) / 60:.1f} |"
        )
    total = sum(int(r["wall"]) for r in rows) / 3600
    lines += ["", f"{len(rows)} runs, {total:.1f} h of run time in all.", ""]
    Path(out).write_text("\n".join(lines))
    print(f"wrote {out} ({len(rows)} runs)")


if __name__ == "__main__":
    main(*sys.argv[1:])
