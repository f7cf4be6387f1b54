"""Loop fps: frames per second of the real training loop, path by path.

paperlib.experiment.training.pretrain on walker, then finetune of `same` on walker_run from that run's last
snapshot, for each size and path, with short frame counts (LOOP_FRAMES), few seed frames and one
eval episode at frame 0 and at the end. Reported: fps of run.json (frames / train_seconds, the evals
included), fps without the evals, and the steady fps after the seed frames and the first
WARM_UPDATES updates (the part with an update every `update_every` frames; one-time costs such as
torch.compile left out), with the share of that steady time spent inside agent.update. The evals
and updates are timed by wrapping paperlib.experiment.training.evaluate and the agent class of pretraining and finetuning within this
process only (on cuda the update share is host time: updates are not synchronised, as in the real
loop).

A loop run whose estimate (from the update timings) would overshoot --budget is skipped, one still
going at the deadline is stopped (its fps so far kept); both are reported, as is a run left out
because its agent computes in bf16 on a CPU that only emulates it (bench.py's `skip`). The cheapest
sizes run first. The simulator (paperlib.experiment.training) is imported only here, and only when a loop runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path

import torch
from matmul_peak import speed_probe
from optimisation_paths import FINETUNE_METHOD, FINETUNE_TASK, PRETRAIN_DOMAIN, REFERENCE_PATH, knobs, path_config
from timing import CpuMeter, fmt_table, pct

from paperlib.experiment.profiles import PROFILES, Profile

# frames of the loop runs: (pretrain frames, finetune frames, seed frames), per size
LOOP_FRAMES = {"paper": (700, 700, 400), "small": (3_000, 3_000, 500)}
LOOP_FRAMES_QUICK = {"paper": (110, 110, 100), "small": (150, 150, 100)}
WARM_UPDATES = 3  # first updates of a loop run, left out of its steady fps (one-time costs, compile)


class _OutOfBudget(Exception):
    """Raised from inside the loop's agent.update once the --budget deadline has passed."""


class _Timers:
    """Wraps paperlib.experiment.training's evaluate and agent class in this process to time evals and updates.

    The first WARM_UPDATES updates of a run (one-time costs: allocator, kernels, torch.compile) are
    timed apart; the steady window starts when they are done.
    """

    def __init__(self, device: torch.device, deadline: float = math.inf):
        self.device = device
        self.deadline = deadline
        self.evals: list[tuple[float, float]] = []
        self.updates = 0
        self.warm_seconds = 0.0  # in the first WARM_UPDATES updates
        self.steady_update_seconds = 0.0  # in the updates after them
        self.steady_start: float | None = None  # when the WARM_UPDATES-th update returned

    @contextlib.contextmanager
    def installed(self):
        # here, not at the top: the update tables need no simulator
        from paperlib.experiment import finetuning, pretraining, training

        timers = self
        orig_eval, orig_agent = training.evaluate, pretraining.DDPGAgent

        def evaluate(*a, **k):
            t0 = time.perf_counter()
            try:
                return orig_eval(*a, **k)
            finally:
                timers.evals.append((t0, time.perf_counter()))

        class TimedAgent(orig_agent):
            def update(self, batch):
                t0 = time.perf_counter()
                out = super().update(batch)
                t1 = time.perf_counter()
                timers.updates += 1
                if timers.updates <= WARM_UPDATES:
                    timers.warm_seconds += t1 - t0
                    if timers.updates == WARM_UPDATES:
                        timers.steady_start = t1
                else:
                    timers.steady_update_seconds += t1 - t0
                if t1 > timers.deadline:
                    raise _OutOfBudget
                return out

        training.evaluate, pretraining.DDPGAgent, finetuning.DDPGAgent = evaluate, TimedAgent, TimedAgent
        try:
            yield self
        finally:
            training.evaluate, pretraining.DDPGAgent, finetuning.DDPGAgent = orig_eval, orig_agent, orig_agent

    def steady(self, end: float, update_every: int) -> dict:
        """fps and update share between the end of the warm updates and `end`."""
        if self.steady_start is None or self.updates <= WARM_UPDATES:
            return dict(warm_update_seconds=round(self.warm_seconds, 2))
        seconds = end - self.steady_start - sum(b - a for a, b in self.evals if a >= self.steady_start and b <= end)
        frames = (self.updates - WARM_UPDATES) * update_every
        return dict(
            warm_update_seconds=round(self.warm_seconds, 2),
            steady_frames=frames,
            steady_seconds=round(seconds, 2),
            fps_steady=round(frames / seconds, 1),
            update_share=round(self.steady_update_seconds / seconds, 3),
        )


def estimate_loop_seconds(updates: list[dict], size: str, path: str, frames) -> float | None:
    """Rough seconds of bench_loop(size, path): its updates at the measured speed (and the first
    updates' one-time cost, twice), plus the frames and the four 1000-step eval episodes at
    ~1 ms a step (env step + act)."""
    pre, fine, seed = frames
    rows = {r["phase"]: r for r in updates if r["size"] == size and r["path"] == path}
    if set(rows) != {"pretrain", "finetune"}:
        return None
    every = path_config(size, path).update_every
    n_pre, n_fine = max(0, pre - seed) / every, max(0, fine - seed) / every
    first = sum(r.get("first_update_s", 0.0) for r in rows.values())
    return (
        (n_pre * rows["pretrain"]["ms_per_update"] + n_fine * rows["finetune"]["ms_per_update"]) / 1e3
        + first
        + (pre + fine + 4 * 1000) * 1e-3
        + 5
    )


def loop_profile(size: str, path: str, frames: tuple[int, int, int]) -> Profile:
    pre, fine, seed = frames
    return dataclasses.replace(
        PROFILES[size],
        name=f"bench-{size}-{path}",
        agent=path_config(size, path),
        replay_capacity=max(pre, fine),
        seed_frames=seed,
        pretrain_frames=pre,
        snapshot_frames=(pre,),
        finetune_frames=fine,
        long_finetune_frames=fine,
        eval_every=max(pre, fine) + 1,
        eval_episodes=1,
        seeds=(0,),
        # no checkpoint I/O inside the measurement (nor a stale one to resume from in --runs-dir)
        checkpoint_every_frames=10**12,
        checkpoint_every_seconds=1e12,
    )


def loop_row(size, path, phase, profile, frames, out_dir: Path, timers: _Timers) -> dict:
    run = json.loads((out_dir / "run.json").read_text())
    train_s = float(run["train_seconds"])
    eval_s = sum(b - a for a, b in timers.evals)
    row = dict(
        size=size,
        path=path,
        phase=phase,
        knobs=knobs(profile.agent, size),
        frames=frames,
        seed_frames=profile.seed_frames,
        train_seconds=train_s,
        fps_run_json=run["frames_per_second"],
        eval_seconds=round(eval_s, 2),
        evals=len(timers.evals),
        fps_excl_eval=round(frames / max(train_s - eval_s, 1e-9), 1),
    )
    if timers.evals:  # the steady window ends where the final eval starts
        row.update(timers.steady(timers.evals[-1][0], profile.agent.update_every))
    return row


def aborted_row(size, path, phase, profile, timers: _Timers) -> dict:
    """What a run stopped at the budget deadline still tells: the steady fps of its updates so far."""
    row = dict(
        size=size,
        path=path,
        phase=phase,
        knobs=knobs(profile.agent, size),
        aborted=True,
        frames=profile.seed_frames + timers.updates * profile.agent.update_every,
        seed_frames=profile.seed_frames,
        evals=len(timers.evals),
    )
    row.update(timers.steady(time.perf_counter(), profile.agent.update_every))
    return row


def bench_loop(size: str, path: str, frames, device, work: Path, deadline: float = math.inf) -> list[dict]:
    """pretrain, then finetune from its snapshot; a run still going at `deadline` is stopped (and
    reported as aborted, with what it measured so far), and a stopped pretrain skips the finetune."""
    from paperlib.pipeline import paths
    from paperlib.pipeline import runs as one_run

    profile = loop_profile(size, path, frames)
    pre_dir, fine_dir = work / f"{size}-{path}" / "pretrain", work / f"{size}-{path}" / "finetune"
    runs = [
        (
            "pretrain",
            profile.pretrain_frames,
            pre_dir,
            lambda: one_run.pretrain(PRETRAIN_DOMAIN, 0, profile, pre_dir, progress=False),
        ),
        (
            "finetune",
            profile.finetune_frames,
            fine_dir,
            lambda: one_run.finetune(
                FINETUNE_TASK,
                FINETUNE_METHOD,
                0,
                profile,
                fine_dir,
                snapshot=paths.snapshot_path_in(pre_dir, profile.pretrain_frames),
                frames=profile.finetune_frames,
                progress=False,
            ),
        ),
    ]
    rows = []
    for phase, n_frames, out_dir, run in runs:
        timers = _Timers(device, deadline)
        probe = speed_probe(device)
        try:
            with timers.installed(), CpuMeter() as meter:
                run()
        except _OutOfBudget:
            rows.append(
                aborted_row(size, path, phase, profile, timers)
                | dict(cpu_others=meter.others, cpu_steal=meter.steal, probe_gflops=probe)
            )
            print(f"[bench]   {size} {path} {phase} stopped at the --budget deadline", flush=True)
            break
        rows.append(
            loop_row(size, path, phase, profile, n_frames, out_dir, timers)
            | dict(cpu_others=meter.others, cpu_steal=meter.steal, probe_gflops=probe)
        )
    return rows


def run_loops(
    updates: list[dict],
    loop_sizes: list[str],
    paths: list[str],
    loop_frames: dict,
    device,
    args,
    t_start: float,
    skip: dict | None = None,
) -> tuple[list[dict], list[dict]]:
    """(loop rows, skipped runs): bench_loop of every loop size (cheapest first, by the plain path's
    estimate from the update rows) and path, within --budget from `t_start`, but those of `skip`
    ({(size, path): why}); then each row's speed-ups over plain."""
    skip = skip or {}
    loops, loops_skipped = [], []
    with contextlib.ExitStack() as stack:
        work = (
            Path(args.runs_dir)
            if args.runs_dir
            else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="paperlib-bench-")))
        )

        def plain_cost(size):  # cheapest sizes first, so a tight budget still gets some
            e = estimate_loop_seconds(updates, size, REFERENCE_PATH, loop_frames.get(size, loop_frames["small"]))
            return math.inf if e is None else e

        for size in sorted(loop_sizes, key=plain_cost):
            for path in paths:
                if (size, path) in skip:
                    loops_skipped.append(dict(size=size, path=path, reason=skip[size, path]))
                    continue
                frames = loop_frames.get(size, loop_frames["small"])
                est = estimate_loop_seconds(updates, size, path, frames)
                left = args.budget - (time.perf_counter() - t_start) if args.budget > 0 else math.inf
                if est is not None and est > left:
                    print(
                        f"[bench] loop: {size} {path} skipped: needs ~{est:.0f} s, {max(left, 0):.0f} s "
                        f"of --budget {args.budget:.0f} s left",
                        flush=True,
                    )
                    loops_skipped.append(dict(size=size, path=path, estimate_s=round(est), left_s=round(max(left, 0))))
                    continue
                print(
                    f"[bench] loop: {size} {path} (frames pretrain, finetune, seed {frames}; ~{est or 0:.0f} s) ...",
                    flush=True,
                )
                t0 = time.perf_counter()
                loops += bench_loop(
                    size, path, frames, device, work, deadline=t_start + args.budget if args.budget > 0 else math.inf
                )
                print(f"[bench]   {time.perf_counter() - t0:.0f} s", flush=True)
    for r in loops:
        ref = next(
            (x for x in loops if x["size"] == r["size"] and x["phase"] == r["phase"] and x["path"] == REFERENCE_PATH),
            None,
        )
        if ref is None:
            continue
        if r.get("fps_steady") and ref.get("fps_steady"):
            r["speedup_steady"] = round(r["fps_steady"] / ref["fps_steady"], 3)
        if r.get("fps_excl_eval") and ref.get("fps_excl_eval"):
            r["speedup_excl_eval"] = round(r["fps_excl_eval"] / ref["fps_excl_eval"], 3)
    return loops, loops_skipped


def report_loops(loops: list[dict], loops_skipped: list[dict], probe_dtype: str = "bf16") -> list[str]:
    """The training-loop table (when any loop ran) and a line per skipped run; `probe_dtype` is the
    speed probe's (matmul_peak.probe_dtype)."""
    out = []
    if loops:
        rows = [
            [
                r["size"],
                r["phase"],
                r["path"] + (" (stopped)" if r.get("aborted") else ""),
                r["frames"],
                r["seed_frames"],
                r.get("train_seconds"),
                r.get("eval_seconds"),
                r.get("fps_run_json"),
                r.get("fps_excl_eval"),
                r.get("fps_steady"),
                r.get("update_share"),
                f"{r['speedup_steady']:.2f}x" if r.get("speedup_steady") else None,
                pct(r.get("cpu_others")),
                r.get("probe_gflops"),
            ]
            for r in loops
        ]
        out += [
            "",
            "Training loop, walker (pretrain: DIAYN on walker_stand; finetune: `same` on walker_run)",
            fmt_table(
                [
                    "size",
                    "phase",
                    "path",
                    "frames",
                    "seed",
                    "train_s",
                    "eval_s",
                    "fps(run.json)",
                    "fps(-eval)",
                    "fps(steady)",
                    "upd share",
                    "speed-up",
                    "other%",
                    "probe",
                ],
                rows,
            ),
            "fps(run.json) = frames / train_seconds (2 evals of 1 episode included); fps(-eval) excludes "
            "them; fps(steady) = frames after the seed frames and the first 3 updates / their time, evals "
            "excluded (an update every update_every frames); upd share = time in agent.update / steady time; speed-up on fps(steady).",
            f"probe = {probe_dtype} GFLOP/s of a short n=1024 matmul just before the row was measured: this VM's "
            "speed drifts by 2x and more within minutes, with nothing else running, so compare rows of "
            "similar probe (and the side-by-side update ratios over the sequential loop ratios).",
            "other% = CPU time other processes (and steal) took during the measurement, % of all cores; "
            "(stopped) = cut at the --budget deadline: frames and fps(steady) are those done so far.",
        ]
    for r in loops_skipped:
        if r.get("reason"):
            out.append(f"loop {r['size']} {r['path']} skipped: {r['reason']}")
            continue
        out.append(
            f"loop {r['size']} {r['path']} skipped: estimated {r['estimate_s']} s, {r['left_s']} s of the "
            "budget left (see --budget)"
        )
    return out
