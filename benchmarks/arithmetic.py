"""Arithmetic: is a run bit-identical only on one machine? The frame-0 evaluation of a fine-tuning run (its
freshly initialised actor, 10 episodes, no update yet) under this machine's arithmetic variants.

Each variant runs in a process of its own, with the same seed, code and settings, differing only in what
the arithmetic of the CPU kernels may depend on: torch's thread count (OMP_NUM_THREADS) and the CPU
kernels torch dispatches to (ATEN_CPU_CAPABILITY, at most what this CPU has). A walker episode is 1,000
chaotic steps: a last-bit difference in one action grows into another return. So if the variants' returns
differ, curves are bit-identical only between runs of one machine and thread count, and two runs that
differ from frame 0 may differ in nothing but the machine they ran on (`make reproducibility` names both
sides' machines, from run.json).

    python benchmarks/arithmetic.py [--profile medium] [--task walker_run] [--out build/arithmetic.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from paperlib.experiment.profiles import get_profile
from paperlib.reporting.registry import machine_name
from paperlib.rl.envs import domain_of

# (name, environment): what differs between the variants; every other variable is this process's
VARIANTS = (
    ("1 thread", {"OMP_NUM_THREADS": "1"}),
    ("1 thread again", {"OMP_NUM_THREADS": "1"}),  # the same arithmetic: it must be identical
    ("2 threads", {"OMP_NUM_THREADS": "2"}),
    ("1 thread, generic kernels", {"OMP_NUM_THREADS": "1", "ATEN_CPU_CAPABILITY": "default"}),
)

_FRAME_0 = """
import json, sys
import torch
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import runs
from paperlib.pipeline.outputs import machine
profile, task, out = get_profile(sys.argv[1]), sys.argv[2], sys.argv[3]
curve = runs.finetune(task, "ddpg", 0, profile, out, frames=1, progress=False)
print(json.dumps(dict(frame_0_return=float(curve["episode_return"].iloc[0]), machine=machine())))
"""


def frame_0(profile: str, task: str, env: dict) -> dict:
    """One variant's frame-0 mean return (and the machine as that process saw it)."""
    with tempfile.TemporaryDirectory() as out:
        r = subprocess.run(
            [sys.executable, "-c", _FRAME_0, profile, task, out],
            env={**os.environ, "MPLBACKEND": "Agg", **env},
            capture_output=True,
            text=True,
        )
    if r.returncode:
        raise RuntimeError(f"the frame-0 evaluation failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="medium", help="whose agent settings and eval episodes (default medium)")
    ap.add_argument("--task", default="walker_run")
    ap.add_argument("--out", type=Path, default=Path("build/arithmetic.json"))
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
        domain_of(args.task)
    except ValueError as e:
        sys.exit(f"error: {e}")

    rows = []
    for name, env in VARIANTS:
        r = frame_0(profile.name, args.task, env)
        rows.append(dict(variant=name, env=env, **r))
        print(f"{name:<28} frame-0 return {r['frame_0_return']!r:<22} ({machine_name(r['machine'])})")
    base = rows[0]["frame_0_return"]
    same = [r["variant"] for r in rows[1:] if r["frame_0_return"] == base]
    other = [r["variant"] for r in rows[1:] if r["frame_0_return"] != base]
    if rows[1]["frame_0_return"] != base:
        verdict = "Not even the same variant twice is identical: this machine's runs are not deterministic."
    else:
        verdict = f"On {rows[0]['machine']['cpu']}: identical to '1 thread': {', '.join(same)}; different: " + (
            f"{', '.join(other)}. A run's numbers depend on the thread count or the CPU kernels: bit-identity "
            "holds only between runs of one machine and thread count."
            if other
            else "none. None of these variants changes a run's numbers here."
        )
    print(verdict)
    result = dict(profile=profile.name, task=args.task, rows=rows, verdict=verdict)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
