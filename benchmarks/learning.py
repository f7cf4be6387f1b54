#!/usr/bin/env python
"""Does the optimised path learn what the plain one learns? Fine-tune `same` with each path, same seeds, compare returns.

Run from the repository root (after the profile's walker pretraining exists, `make pretrain-walker`):

    python benchmarks/learning.py [--profile small] [--paths plain,optimised,bf16,batched] [--seeds 0,1,2] [--jobs 2]

Every run is paperlib.pipeline.runs.finetune of method `same` on walker_run from the same pretraining
snapshot (the profile's last one, pretraining seed --snapshot-seed), with the profile's fine-tuning
frames and evaluation; only the agent's optimisation knobs differ between paths (the paths of
benchmarks/optimisation_paths.py: `plain` = eager fp32, `optimised` = the profile's own settings, `bf16` = bf16
autocast), and `batched`: the profile's own settings with every seed a member of one batched run
(paperlib/experiment/batched.py) instead of a single run each. A path "learns the same" when its mean
final return is within two standard errors of the difference from the reference path's (Welch; `plain`
unless --reference names another); with a handful of seeds this catches a broken path, not a 5% shift.
A path whose agent settings differ from those the snapshot was pretrained under is refused up front, as
fine-tuning would refuse the snapshot (at `small`, `plain` turns off its fused Adam: judge batched members
there with `--paths optimised,batched --reference optimised`).
Results go to --out (JSON) and are printed as a table. This is a benchmark, not a test: it takes
minutes (about two per run and core at `small`).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # optimisation_paths.py beside this file: its PATHS
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's paperlib

from optimisation_paths import PATHS  # noqa: E402
from timing import bf16_not_native  # noqa: E402

from paperlib.experiment.pretraining import DIAYN  # noqa: E402
from paperlib.experiment.profiles import PROFILES, get_profile, with_agent  # noqa: E402
from paperlib.experiment.snapshots import load_snapshot  # noqa: E402
from paperlib.pipeline.outputs import final_returns  # noqa: E402
from paperlib.pipeline.runs import PretrainRun  # noqa: E402

TASK, METHOD, DOMAIN = "walker_run", "same", "walker"
BATCHED = "batched"  # not an optimisation path: the profile's own settings, all seeds in one batched run
CHOICES = (*PATHS, BATCHED)


def _run(job: dict) -> list[dict]:
    """One fine-tuning run (or, for `batched`, one batched run of all seeds) in a fresh process with one torch
    thread (as the DAG runs them); a row per seed."""
    import torch

    torch.set_num_threads(1)
    from paperlib.pipeline import runs

    t0 = time.perf_counter()
    if job["path"] == BATCHED:
        profile = get_profile(job["profile"])
        dirs = [Path(job["out_dir"]) / f"seed{s}" for s in job["seeds"]]
        snaps = [job["snapshot"]] * len(dirs)
        curves = runs.finetune_batched(TASK, METHOD, job["seeds"], profile, dirs, snaps, progress=False)
    else:
        profile = with_agent(get_profile(job["profile"]), **PATHS[job["path"]])
        curves = [runs.finetune(TASK, METHOD, job["seeds"][0], profile, job["out_dir"], snapshot=job["snapshot"],
                                progress=False)]  # fmt: skip
    seconds = round(time.perf_counter() - t0, 1)
    return [
        dict(
            path=job["path"], seed=seed, final_return=float(final_returns(c)["episode_return"].iloc[0]), seconds=seconds
        )
        for seed, c in zip(job["seeds"], curves)
    ]


def summarise(rows: list[dict], paths: list[str], reference: str = "plain") -> dict:
    """Per path: the final return's mean and s.e. over seeds, its difference from the reference path's, and
    whether that difference is within 2 combined standard errors (`learns_the_same`; None for the reference)."""
    summary = {}
    for p in paths:
        returns = [r["final_return"] for r in rows if r["path"] == p]
        summary[p] = dict(
            mean=statistics.fmean(returns), se=statistics.stdev(returns) / math.sqrt(len(returns)), n=len(returns)
        )
    base = summary[reference]
    for p in paths:
        s = summary[p]
        s["diff_vs_reference"] = s["mean"] - base["mean"]
        s["se_diff"] = math.sqrt(s["se"] ** 2 + base["se"] ** 2)
        s["learns_the_same"] = bool(abs(s["diff_vs_reference"]) <= 2 * s["se_diff"]) if p != reference else None
    return summary


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="small", help=f"one of {', '.join(PROFILES)} (default small)")
    ap.add_argument(
        "--paths",
        default=None,
        help=f"comma-separated, of {', '.join(CHOICES)} (default plain,optimised, and bf16 where it is native)",
    )
    ap.add_argument(
        "--reference",
        default="plain",
        help="the path the others are judged against (default plain; optimised: single runs of the profile's own "
        "settings, what batched members replicate)",
    )
    ap.add_argument("--seeds", default="0,1,2", help="fine-tuning seeds, comma-separated (default 0,1,2)")
    ap.add_argument("--snapshot-seed", type=int, default=0, help="pretraining seed of the snapshot (default 0)")
    ap.add_argument("--build", default="build", help="the DAG's build folder (default build)")
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time, one core each (default 2)")
    ap.add_argument("--out", default=None, help="JSON results (default <build>/bench_learning_<profile>.json)")
    args = ap.parse_args(argv)

    # every check before any run
    profile = get_profile(args.profile)
    import torch

    from paperlib.rl.agents import resolve_device

    emulated = bf16_not_native(torch.device(resolve_device()))
    default = "plain,optimised" + ("" if emulated else ",bf16")
    paths = [p for p in (args.paths or default).split(",") if p]
    for p in [*paths, args.reference]:
        if p not in CHOICES:
            ap.error(f"unknown path {p!r}; valid: {', '.join(CHOICES)}")
        if emulated and PATHS.get(p, {}).get("precision") == "bf16":
            ap.error(f"path {p!r} computes in bf16, and {emulated}: run it on a GPU or a CPU with native bf16")
    if args.reference == BATCHED:
        ap.error("--reference must be a path of single runs, not batched")
    if args.reference not in paths:
        paths.insert(0, args.reference)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s]
    except ValueError:
        ap.error(f"--seeds must be comma-separated integers; got {args.seeds!r}")
    if len(set(seeds)) < 2:
        ap.error(f"--seeds needs at least two distinct seeds (a standard error needs two); got {args.seeds!r}")
    snapshot = PretrainRun(DOMAIN, args.snapshot_seed).snapshot(args.build, profile)  # the one fine-tuning loads
    for p in paths:  # the check each path's fine-tuning makes (exists, domain, sizes, settings), before any run
        try:
            load_snapshot(snapshot, TASK, with_agent(profile, **PATHS.get(p, {})), DIAYN())
        except (FileNotFoundError, ValueError) as e:
            if not PATHS.get(p) or isinstance(e, FileNotFoundError):
                ap.error(str(e))
            ap.error(
                f"path {p!r} fine-tunes with other agent settings than the snapshot was pretrained under, and "
                f"fine-tuning refuses such a snapshot ({e}). Leave {p!r} out; to judge against single runs of "
                f"the profile's own settings: --paths optimised,... --reference optimised"
            )
    out = Path(args.out or Path(args.build) / f"bench_learning_{profile.name}.json")

    with tempfile.TemporaryDirectory(prefix="paperlib-learning-") as work:
        jobs = [
            dict(
                profile=profile.name,
                path=p,
                seeds=[s],
                snapshot=str(snapshot),
                out_dir=str(Path(work) / p / f"seed{s}"),
            )
            for s in seeds
            for p in paths
            if p != BATCHED
        ]
        if BATCHED in paths:  # first: the longest job
            jobs.insert(0, dict(profile=profile.name, path=BATCHED, seeds=seeds, snapshot=str(snapshot),
                                out_dir=str(Path(work) / BATCHED)))  # fmt: skip
        print(
            f"[learning] {len(jobs)} jobs of {METHOD} on {TASK} ({profile.finetune_frames} frames, "
            f"profile {profile.name}, snapshot {snapshot}), {args.jobs} at a time ...",
            flush=True,
        )
        t0 = time.perf_counter()
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            rows = []
            for job_rows in pool.imap_unordered(_run, jobs):
                for r in job_rows:
                    print(
                        f"[learning]   {r['path']:>10} seed {r['seed']}: final return {r['final_return']:.1f} "
                        f"({r['seconds']:.0f} s)",
                        flush=True,
                    )
                    rows.append(r)
    rows.sort(key=lambda r: (paths.index(r["path"]), r["seed"]))

    summary = summarise(rows, paths, args.reference)
    ref = args.reference

    print(f"\nfinal return of {METHOD} on {TASK}, profile {profile.name}, seeds {seeds}, mean ± s.e.:")
    print(f"{'path':>10} | {'return':>14} | {'minus ' + ref:>16} | same as {ref} (|diff| <= 2 s.e.)")
    for p in paths:
        s = summary[p]
        same = "" if p == ref else ("yes" if s["learns_the_same"] else "NO")
        diff = "" if p == ref else f"{s['diff_vs_reference']:+.1f} ± {s['se_diff']:.1f}"
        print(f"{p:>10} | {s['mean']:7.1f} ± {s['se']:4.1f} | {diff:>16} | {same}")
    result = dict(
        profile=profile.name,
        task=TASK,
        method=METHOD,
        frames=profile.finetune_frames,
        seeds=seeds,
        reference=ref,
        snapshot=str(snapshot),
        paths={p: PATHS.get(p, "the profile's own settings, the seeds batched") for p in paths},
        runs=rows,
        summary=summary,
        seconds=round(time.perf_counter() - t0, 1),
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {out}")
    return result


if __name__ == "__main__":
    main()
