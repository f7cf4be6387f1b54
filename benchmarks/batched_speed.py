"""Batched runs' speed: N members in one process against N single runs, per member, on this machine's one thread.

Two measurements, each side by side in one run (alternating rounds, so that the machine's drift hits both):
  update: ms per member-update of `BatchedDDPGAgent.update` over N members (N = --members), against one
          `DDPGAgent.update` (N = 1 single), on random batches with walker's sizes (optimisation_paths: obs 24,
          action 6, 16 skills), at the profile's agent (width, batch, Adam): DIAYN pretraining and `same`'s fine-tuning;
  loop:   frames per second per member of the real training loop (DIAYN pretraining on walker, short runs,
          one eval episode at the start and at the end), for --loop-members members batched against as many
          single runs one after the other, each run of --loop-frames frames after --loop-seed-frames.
The loop's per-member speed is also set against URLB's own code: its speed-up over single runs here, times the
ratio of single runs to URLB measured side by side on this machine (URLB_FPS, SINGLE_FPS_BESIDE_URLB).

Writes the tables as JSON (--out) and prints them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from optimisation_paths import make_agent, make_batch
from timing import CpuMeter, fmt_table, machine_info

from paperlib.experiment import batched
from paperlib.experiment.pretraining import pretrain
from paperlib.experiment.profiles import PROFILES, get_profile
from paperlib.rl.batched import BatchedDDPGAgent

CPU = torch.device("cpu")
# URLB's own code against this project's single runs, side by side on this machine (DIAYN pretraining on walker,
# width 256 and batch 256: medium's agent, one thread each, two runs on two cores): frames per second, lowest and
# highest. A batched member's rate against URLB is its speed-up over single runs measured here, times that ratio:
# the machine's speed drifts, and other work may share it, so fps measured now cannot be set against fps then.
URLB_FPS = (45.0, 54.0)
SINGLE_FPS_BESIDE_URLB = (102.0, 106.0)
URLB_WIDTH = 256


def update_table(profile, members: list[int], rounds: int, calls: int) -> list[dict]:
    """ms per member-update, batched at each N against the single agent, in alternating rounds."""
    cfg = profile.agent
    rows = []
    for phase in ("pretrain", "finetune"):
        single = make_agent(cfg, phase, CPU, 0)
        single_batch = make_batch(single, cfg.batch_size, CPU, 0)
        timed = {"single": lambda a=single, b=single_batch: a.update(b)}
        for n in members:
            agents = [make_agent(cfg, phase, CPU, s) for s in range(n)]
            agent = BatchedDDPGAgent(agents, [torch.Generator().manual_seed(s) for s in range(n)])
            batches = [make_batch(agents[0], cfg.batch_size, CPU, s) for s in range(n)]
            stacked = {k: torch.stack([b[k] for b in batches]) for k in batches[0]}
            timed[n] = lambda a=agent, b=stacked: a.update(b)
        for fn in timed.values():  # warm: first calls allocate
            fn(), fn()
        seconds = {key: [] for key in timed}
        for _ in range(rounds):
            for key, fn in timed.items():
                t0 = time.perf_counter()
                for _ in range(calls):
                    fn()
                seconds[key].append((time.perf_counter() - t0) / calls)
        single_ms = 1e3 * statistics.median(seconds["single"])
        rows.append(dict(phase=phase, members=1, kind="single", ms_per_member_update=single_ms, speedup=1.0))
        for n in members:
            ms = 1e3 * statistics.median(seconds[n]) / n
            rows.append(dict(phase=phase, members=n, kind="batched", ms_per_member_update=ms, speedup=single_ms / ms))
    return rows


def loop_table(profile, n: int, frames: int, seed_frames: int, rounds: int) -> list[dict]:
    """Frames per second per member of the real loop: n members batched against n single runs, alternating."""
    p = dataclasses.replace(
        profile, pretrain_frames=frames, seed_frames=seed_frames, snapshot_frames=(frames,), eval_every=frames,
        eval_episodes=1, checkpoint_every_frames=10**9, checkpoint_every_seconds=1e9,
    )  # fmt: skip
    seeds = list(range(n))
    walls = {"single": [], "batched": []}
    for _ in range(rounds):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            for s in seeds:
                pretrain("walker", s, p, Path(tmp) / f"single{s}", progress=False)
            walls["single"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            batched.pretrain_members("walker", seeds, p, [Path(tmp) / f"member{s}" for s in seeds], progress=False)
            walls["batched"].append(time.perf_counter() - t0)
    rows = []
    for kind, w in walls.items():
        fps = n * frames / statistics.median(w)
        rows.append(dict(kind=kind, members=n, frames=frames, fps_per_member=fps, wall_s=statistics.median(w)))
    single_fps = rows[0]["fps_per_member"]
    for row in rows:
        row["speedup"] = row["fps_per_member"] / single_fps
        at_urlbs_sizes = profile.agent.hidden_dim == URLB_WIDTH  # elsewhere a ratio to URLB would mean nothing
        ours_vs_urlb = (SINGLE_FPS_BESIDE_URLB[0] / URLB_FPS[1], SINGLE_FPS_BESIDE_URLB[1] / URLB_FPS[0])
        row["vs_urlb"] = [row["speedup"] * r for r in ours_vs_urlb] if at_urlbs_sizes else None
    return rows


def report(result: dict) -> str:
    up = [[r["phase"], r["kind"], r["members"], f"{r['ms_per_member_update']:.2f}", f"{r['speedup']:.2f}x"]
          for r in result["update"]]  # fmt: skip
    lines = [
        f"batched runs at {result['profile']} sizes (width {result['width']}, batch {result['batch']}), "
        f"one thread; other processes used {result['others']:.0%} of the CPUs",
        "",
        fmt_table(["phase", "kind", "N", "ms per member-update", "speed-up"], up),
    ]
    if result["loop"]:
        lp = [[r["kind"], r["members"], f"{r['fps_per_member']:.1f}", f"{r['speedup']:.2f}x",
               f"{r['vs_urlb'][0]:.2f}-{r['vs_urlb'][1]:.2f}x" if r["vs_urlb"] else "(other sizes)"]
              for r in result["loop"]]  # fmt: skip
        lines += [
            "",
            f"the real loop: DIAYN pretraining on walker, {result['loop'][0]['frames']} frames a run",
            fmt_table(["kind", "N", "fps per member", "speed-up", "vs URLB"], lp),
        ]
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="medium", help=f"whose agent sizes: {', '.join(PROFILES)}")
    ap.add_argument("--members", default="1,2,5,10", help="member counts of the update table")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=10, help="updates per timed round")
    ap.add_argument("--loop-members", type=int, default=5)
    ap.add_argument("--loop-frames", type=int, default=6_000)
    ap.add_argument("--loop-seed-frames", type=int, default=1_000)
    ap.add_argument("--loop-rounds", type=int, default=1)
    ap.add_argument("--no-loop", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("build/batched_speed.json"))
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
        members = [int(x) for x in args.members.split(",")]
        if any(n < 1 for n in members) or args.loop_members < 1:
            raise ValueError(f"member counts must be at least 1, got {args.members} and {args.loop_members}")
        if not 0 < args.loop_seed_frames < args.loop_frames:
            raise ValueError(f"--loop-seed-frames must be above 0 and below --loop-frames ({args.loop_frames})")
        if profile.agent.precision != "fp32":
            raise ValueError(f"profile {profile.name!r} computes in {profile.agent.precision}; batched runs are fp32")
    except ValueError as e:
        sys.exit(f"error: {e}")
    torch.set_num_threads(1)
    with CpuMeter() as meter:
        update = update_table(profile, members, args.rounds, args.calls)
        loop = [] if args.no_loop else loop_table(profile, args.loop_members, args.loop_frames, args.loop_seed_frames,
                                                  args.loop_rounds)  # fmt: skip
    result = dict(
        profile=profile.name, width=profile.agent.hidden_dim, batch=profile.agent.batch_size, others=meter.others,
        urlb_fps=URLB_FPS, update=update, loop=loop, machine=machine_info(torch.device("cpu")),
    )  # fmt: skip
    print(report(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, default=str))
    return result


if __name__ == "__main__":
    main()
