"""Env step cost: the milliseconds of one environment step (random actions, resets included) of a task per
domain, one torch thread, and what that cost means for a run's speed in each domain.

A run's frame is one env step plus its share of the updates (one every `update_every` frames). So a run's
frames per second measured in one domain (`--fps` of `--task`'s domain, e.g. walker fine-tuning at 120)
predicts another's, update cost held equal, as 1 / (1/fps - step there + step here): what `make status`
cannot know until a run of that domain is done (the networks' input sizes differ a little, too).

    python benchmarks/env_step.py [--tasks walker_run quadruped_run jaco_reach_top_left] [--steps 2000]
        [--fps 120 --task walker_run] [--out build/env_step.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from paperlib.pipeline.outputs import machine as this_machine
from paperlib.reporting.registry import machine_name
from paperlib.rl.envs import dims, domain_of, make_env

ONE_PER_DOMAIN = ("walker_run", "quadruped_run", "jaco_reach_top_left")


def step_ms(task: str, steps: int, seed: int = 0) -> float:
    """Mean milliseconds per env step over `steps` random-action steps (an episode's reset counted in)."""
    env, (_, action_dim) = make_env(task, seed), dims(task)
    rng = np.random.default_rng(seed)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        if env.step(rng.uniform(-1, 1, action_dim).astype(np.float32)).last():
            env.reset()
    return (time.perf_counter() - start) / steps * 1e3


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(ONE_PER_DOMAIN))
    ap.add_argument("--steps", type=int, default=2_000)
    ap.add_argument("--fps", type=float, default=None, help="a run's measured frames per second in --task")
    ap.add_argument("--task", default="walker_run", help="the task --fps was measured on (default walker_run)")
    ap.add_argument("--out", type=Path, default=Path("build/env_step.json"))
    args = ap.parse_args(argv)
    try:
        for task in [*args.tasks, args.task]:
            domain_of(task)
        if args.steps < 1 or (args.fps is not None and args.fps <= 0):
            raise ValueError(f"--steps must be at least 1 and --fps above 0 (got {args.steps}, {args.fps})")
    except ValueError as e:
        sys.exit(f"error: {e}")
    torch.set_num_threads(1)
    cost = {t: step_ms(t, args.steps) for t in dict.fromkeys([*args.tasks, args.task])}
    rows = []
    for task in args.tasks:
        row = dict(task=task, domain=domain_of(task), step_ms=cost[task])
        if args.fps:
            frame_ms = 1e3 / args.fps - cost[args.task] + cost[task]
            row["predicted_fps"] = 1e3 / frame_ms if frame_ms > 0 else None
        rows.append(row)
        predicted = f", a run at {row['predicted_fps']:.0f} fps" if row.get("predicted_fps") else ""
        print(f"{task:<24} {row['step_ms']:.2f} ms per env step{predicted}")
    machine = this_machine()
    if args.fps:
        print(f"(predicted from {args.fps:g} fps on {args.task}, update cost held equal; {machine_name(machine)})")
    result = dict(steps=args.steps, fps=args.fps, fps_task=args.task, machine=machine, rows=rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
