"""`make status`: each run of a profile as committed / done / running / interrupted / stale / missing, the time
left, and the final returns of the fine-tunings done so far."""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
from pathlib import Path

import pandas as pd

from paperlib.commands.keep import making_words
from paperlib.experiment.profiles import Profile, get_profile
from paperlib.pipeline import paths, store
from paperlib.pipeline.launch import holder, lock_path
from paperlib.pipeline.outputs import read_json
from paperlib.pipeline.runs import FinetuneRun, fingerprint_like, target
from paperlib.pipeline.store import why_stale
from paperlib.reporting import registry
from paperlib.rl.envs import domain_of

FINISHED = ("committed", "done")  # states with nothing left to run: in the results store, or made in the build
MADE_HERE = ("done", "running", "interrupted")  # a run made, or being made, in the build surveyed
_PROGRESS = re.compile(r"(\d+)/\d+ \[(?:(\d+):)?(\d+):(\d+)<")  # tqdm's "61599/300000 [20:01<" (h:mm:ss past an hour)


def _live_log(tgt: Path) -> Path | None:
    """A run's log, if it is this make's: one older than the run's lock was taken is an earlier make's (a
    notebook in JupyterLab writes none)."""
    log, lock = Path(f"{tgt}.log"), lock_path(tgt)
    if log.exists() and not (lock.exists() and log.stat().st_mtime < lock.stat().st_mtime):
        return log
    return None


def bar_updates(log: Path | None) -> list[tuple[int, int]]:
    """The (frame, seconds elapsed) of the progress bar's updates near the end of a run's log, since its last
    start (a resumed run's bar counts its frames on from the checkpoint but its clock from 0)."""
    if log is None:
        return []
    text = log.read_text(errors="replace")[-20_000:]
    found = [(int(n), int(h or 0) * 3600 + int(m) * 60 + int(s)) for n, h, m, s in _PROGRESS.findall(text)]
    starts = [i for i in range(1, len(found)) if found[i][1] < found[i - 1][1]]
    return found[starts[-1] :] if starts else found


def latest_frame(folder: Path, tgt: Path) -> int | None:
    """The newest frame a run in progress reports: its log's progress bar, else its newest checkpoint."""
    updates = bar_updates(_live_log(tgt))
    if updates:
        return updates[-1][0]
    ckpts = sorted((folder / "checkpoints").glob("ckpt_*.pt"))
    return int(ckpts[-1].stem.split("_")[1]) if ckpts else None


def recent_fps(tgt: Path, seed_frames: int = 0, window_s: int = 600) -> float | None:
    """A running run's frames per second over the last `window_s` seconds of its progress bar past its
    `seed_frames` (None before a minute of them): this machine's speed now, which sizes the time left before
    any run of its kind is done (a fresh build's first hour, when the profile's estimate may be 3x off). Seed
    frames make no updates and run several times faster, so a bar just past them would overstate it."""
    updates = [u for u in bar_updates(_live_log(tgt)) if u[0] >= seed_frames]
    if not updates:
        return None
    frame, now = updates[-1]
    first_frame, then = next(u for u in updates if u[1] >= now - window_s)
    return (frame - first_frame) / (now - then) if now - then >= 60 else None


def run_state(run, build, profile) -> dict:
    folder, tgt = run.folder(build, profile), target(run, build, profile)
    domain = getattr(run, "domain", None) or domain_of(run.task)
    row = dict(run=run.name, kind=type(run).__name__, domain=domain, frames=run.frames(profile), folder=str(folder))
    row["needs"] = [need.name for need in run.needs()]
    who = holder(tgt)
    record = paths.made_with_file(folder)
    if who is not None:
        row.update(state="running", by=who, frame=latest_frame(folder, tgt), fps=recent_fps(tgt, profile.seed_frames))
    elif tgt.exists():
        try:
            recorded, info = read_json(record, missing={}), read_json(folder / "run.json", missing={})
        except ValueError as damaged:  # one damaged run is named, and the others still counted
            row.update(state="stale", why=str(damaged))
            return row
        current = fingerprint_like(run, profile, recorded)  # a batched member's, for a member made batched
        row.update(state="done" if recorded.get("digest") == current["digest"] else "stale")
        if row["state"] == "stale":
            row["why"] = why_stale(recorded, current, made_at(folder, recorded, info))
        if row["state"] == "done" and isinstance(run, FinetuneRun) and run.eval_table(build, profile).exists():
            last = pd.read_csv(run.eval_table(build, profile)).iloc[-1]
            row.update(task=run.task, column=condition(run, profile))
            row.update(final=float(last["episode_return"]), final_frame=int(last["frame"]))
        if info:
            row.update(_speed(info, tgt))
    elif record.exists() and all(f.exists() for f in run.outputs(build, profile)):
        # a result, but no executed notebook: trained outside make (a notebook in JupyterLab)
        row.update(state="stale", why="trained in a notebook, not by make (no executed notebook): make re-runs it")
    elif (folder / "checkpoints").exists() and any((folder / "checkpoints").glob("ckpt_*.pt")):
        # its last make's progress bar measures this machine as well as a running one does
        row.update(state="interrupted", frame=latest_frame(folder, tgt), fps=recent_fps(tgt, profile.seed_frames))
    else:
        row.update(state="missing")
    committed, why, record = store.judge(run, profile)
    if row["state"] in ("running", "interrupted") and committed == "current":
        # made again here (a pretraining, for its snapshots): the store's making stands
        where = f"at frame {row['frame']:,}" if row.get("frame") is not None else "started"
        by = f", {row['by']}" if row["state"] == "running" else ", stopped part-way"
        row.update(built=row["state"], state="committed", remake=f"being made again here, {where}{by}")
        return row
    if row["state"] == "running":
        return row
    if committed == "current":
        row.update(built=row["state"])  # what make finds in the build: its fine-tunings depend on that
        row.update(state="committed", fps=record.get("fps"), train_s=record.get("wall_s"))
        row.pop("why", None)
        if row["built"] == "done" and "snapshots" in record:
            words = making_words(*store.making_built(run, folder, record, profile), record, build)
            row.update(making_here=f"built here: {words}")
        if isinstance(run, FinetuneRun):
            last = pd.read_csv(store.folder(run, profile) / "eval.csv").iloc[-1]
            row.update(task=run.task, column=condition(run, profile))
            row.update(final=float(last["episode_return"]), final_frame=int(last["frame"]))
    elif committed == "stale" and row["state"] in ("missing", "interrupted"):
        row.update(state="stale", why=f"committed, but {why}")
    return row


def _speed(info: dict, tgt: Path) -> dict:
    """A finished run's speed: frames per second and training seconds (its run.json), and the notebook's own
    time beside them (papermill records it: start-up, evaluation tables, plots)."""
    speed = dict(fps=info.get("frames_per_second"), train_s=info.get("train_seconds"))
    nb_seconds = json.loads(tgt.read_text()).get("metadata", {}).get("papermill", {}).get("duration")
    if nb_seconds and speed["train_s"]:
        speed["overhead_s"] = max(0.0, nb_seconds - speed["train_s"])
    return speed


def timed_elsewhere(profile: Profile, build, rows: list[dict]) -> list[dict]:
    """The speeds that `rows` lack, of the profile's finished runs not among them (other figures' than those
    asked about), so that a domain measured there sizes the time left here: from run.json in the build, else
    from the run's committed record, current or not (a run made by other code measures the machine as well)."""
    speed_of = {r["run"]: r.get("fps") for r in rows}
    out = []
    for run in registry.all_runs(profile):
        if speed_of.get(run.name) is not None:
            continue
        tgt, run_json = target(run, build, profile), run.folder(build, profile) / "run.json"
        row = dict(run=run.name, kind=type(run).__name__, domain=getattr(run, "domain", None) or domain_of(run.task))
        record = store.read_record(run, profile)
        if run.name not in speed_of and tgt.exists() and run_json.exists():
            row.update(state="done", **_speed(json.loads(run_json.read_text()), tgt))
        elif record and record.get("fps"):
            row.update(state="committed", fps=record["fps"])
        if row.get("fps") is not None:
            out.append(row)
    return out


def condition(run: FinetuneRun, profile: Profile) -> str:
    """A fine-tuning's method, and its snapshot and budget where they are not the profile's protocol."""
    label = run.method
    if run.snapshot_frame not in (0, profile.pretrain_frames):  # the snapshot `FinetuneRun.of` loads
        label += f" from {run.snapshot_frame:,}"
    if run.budget != profile.finetune_frames:
        label += f" for {run.budget:,}"
    return label


def made_at(folder: Path, recorded: dict, info: dict) -> str | None:
    """The commit whose code the run's record stands for: the last adoption's, if the record is the one it
    stamped, else the commit the run was made at ('+dirty' for uncommitted code); None if unknown."""
    last = paths.current_adoption(folder, recorded.get("digest"))
    if last:
        return last["to"]
    code = info.get("code") or {}
    return code["commit"] + ("+dirty" if code.get("dirty") else "") if code.get("commit") else None


def _duration(seconds: float) -> str:
    h, rem = divmod(int(seconds), 3600)
    return f"{h} h {rem // 60:02d} min" if h else f"{rem // 60} min"


def made_here(row: dict) -> bool:
    """Whether a run was made (or is running, or was stopped part-way) in the build surveyed: its speed is this
    machine's as it is now, where a committed record's may be another machine's, or this one's on a day it ran
    slower or faster."""
    return row.get("state") in MADE_HERE or row.get("built") in MADE_HERE


def _median(rows: list[dict], like: dict, key: str, default: float) -> float:
    """The median `key` of the runs of `like`'s kind in its domain, made here if any are (`made_here`), else
    of all of them; else of its kind in any domain, made here first; else `default`."""
    for same in (
        lambda r: r["kind"] == like["kind"] and r["domain"] == like["domain"],
        lambda r: r["kind"] == like["kind"],
    ):
        seen = [r for r in rows if same(r) and r.get(key) is not None]
        if seen:
            return statistics.median(r[key] for r in ([r for r in seen if made_here(r)] or seen))
    return default


def expected_fps(row: dict, rows: list[dict], profile) -> float:
    """A run's frames per second to come: as its kind's runs in its domain (a jaco env step costs 7x a
    walker one, a jaco run about 1.3x: benchmarks/env_step.py), those made here first, else in any domain,
    else the profile's estimate."""
    return _median(rows, row, "fps", profile.resources.frames_per_second)


KIND_NAMES = {"PretrainRun": "pretraining", "FinetuneRun": "fine-tunings", "ContrastiveRun": "contrastive runs"}


def unmeasured(rows: list[dict], timed: list[dict] | None = None) -> tuple[list[str], list[str]]:
    """The kinds of run to go among `rows` in a domain with no speed measured there, by them or by `timed`
    ('jaco fine-tunings'): those whose kind is measured in another domain (their time guessed from those
    runs), then those whose kind is measured nowhere (the profile's estimate)."""
    timed = rows if timed is None else timed
    measured = {(r["kind"], r["domain"]) for r in timed if r.get("fps") is not None}
    to_go = {(r["kind"], r["domain"]) for r in rows if r["state"] not in FINISHED} - measured
    names = [
        (kind, f"{domain} {KIND_NAMES.get(kind, kind)}") for kind, domain in sorted(to_go, key=lambda k: (k[1], k[0]))
    ]
    kinds = {kind for kind, _ in measured}
    return [n for k, n in names if k in kinds], [n for k, n in names if k not in kinds]


def seconds_left(these: list[dict], rows: list[dict], profile: Profile) -> float:
    """The run time `these` runs still need, one after another: each run's frames to go at its expected
    frames per second (from all of `rows`), plus the notebook's own overhead; a committed pretraining to
    train again for its snapshot (`remake`) counts too."""
    return sum(
        (r["frames"] - (r.get("frame") or 0)) / expected_fps(r, rows, profile) + _median(rows, r, "overhead_s", 0.0)
        for r in these
        if r["state"] not in FINISHED or r.get("remake")
    )


def time_left(these: list[dict], rows: list[dict], profile: Profile, jobs: int) -> float:
    """The wall time `these` runs still need at `jobs` at a time: their run time shared by the cores, but never
    less than their longest chain (a run is not split across cores, and a fine-tuning waits for the
    pretraining it loads when that is among them), so that one run left reads as its own time."""
    own = {r["run"]: seconds_left([r], rows, profile) for r in these}
    by_name = {r["run"]: r for r in these}

    def chain(row: dict) -> float:  # the row's own time after the slowest of its needs still to make
        return own[row["run"]] + max((chain(by_name[n]) for n in row.get("needs", ()) if own.get(n)), default=0.0)

    return max([sum(own.values()) / jobs, *map(chain, these)])


def to_make(rows: list[dict]) -> list[dict]:
    """The rows that make still runs for these runs: those not finished, and a committed pretraining trained
    again (`remake`) only where one of them still to make loads its snapshot (else make leaves it as it is)."""
    loaded = {n for r in rows if r["state"] not in FINISHED for n in r.get("needs", ())}
    return [r for r in rows if r["state"] not in FINISHED or (r.get("remake") and r["run"] in loaded)]


def by_figure(
    profile: Profile, rows: list[dict], figure_ids=None, jobs: int | None = None, timed: list[dict] = ()
) -> list[dict]:
    """For each figure (or those named): how many of the runs it needs are done, and the time its runs alone
    still need at `jobs` at a time (speeds from `rows` and `timed`, other runs' of the build); a figure with
    every run done can be drawn (and published) already."""
    by_name = {r["run"]: r for r in rows}
    jobs = jobs or os.cpu_count() or 1
    out = []
    for figure_id in figure_ids or list(registry.FIGURES):
        runs = registry.all_runs(profile, [figure_id])
        mine = [by_name[r.name] for r in runs]
        done = sum(r["state"] in FINISHED for r in mine)
        committed = sum(r["state"] == "committed" for r in mine)
        left = time_left(to_make(mine), [*rows, *timed], profile, jobs)
        out.append(dict(figure=figure_id, done=done, committed=committed, runs=len(mine), left_s=left))
    return out


def survey(profile: Profile, build: str, figure_ids=None) -> tuple[list[dict], list[dict]]:
    """Every run of the profile (or of the figures named) with its state, and the speeds measured outside them
    (`timed_elsewhere`: other runs of the build or of the store)."""
    runs = registry.all_runs(profile, figure_ids)
    rows = [run_state(r, build, profile) for r in runs]
    by_name = {r["run"]: r for r in rows}
    for run, row in zip(runs, rows):
        for need in run.needs():
            need_row, need_target = by_name[need.name], target(need, build, profile)
            if row["state"] == "done":  # done, but on a pretraining that make re-makes first (or made since)
                built = need_row.get("built", need_row["state"])  # a pretraining committed, but stale in the build
                if built not in FINISHED or not need_target.exists():  # its snapshot is needed here
                    row.update(state="stale", why=f"{need.name} is {built} here: make re-makes it, then this")
                elif need_target.stat().st_mtime > target(run, build, profile).stat().st_mtime:
                    row.update(state="stale", why=f"{need.name} was made again since: make re-runs this")
                if row["state"] == "stale":  # not a current result: no final return to show
                    row.pop("final", None)
            # still to make, it loads the pretraining's snapshot, which the store does not keep: a committed
            # pretraining whose target is not in this build is trained again first, its time counted. (Not judged
            # by this checkout's code: a long run's build, read from another checkout, was made by its own commit's.)
            if row["state"] not in FINISHED and need_row["state"] == "committed" and not need_target.exists():
                need_row.setdefault("remake", f"{run.name} loads its snapshot, which the store does not keep")
    return rows, timed_elsewhere(profile, build, rows)


def summary_of(profile: Profile, rows: list[dict], elsewhere: list[dict], jobs: int, figure_ids=None) -> str:
    """One paragraph: the runs' counts by state and the time left at `jobs` at a time, with the kinds of run
    whose speed is guessed."""
    states = ("committed", "done", "running", "interrupted", "stale", "missing")
    counts = {s: sum(r["state"] == s for r in rows) for s in states}
    timed = [*rows, *elsewhere]
    pending = to_make(rows)
    left = time_left(pending, timed, profile, jobs)
    measured = any(r.get("fps") for r in timed)
    from_others, from_profile = unmeasured(rows, timed) if measured else ([], [])
    guesses = [f"{', '.join(from_others)} (guessed from other domains' runs of their kind)"] if from_others else []
    if from_profile:
        fps = profile.resources.frames_per_second
        guesses.append(
            f"{', '.join(from_profile)} (the profile's estimate, {fps:.0f} fps: none of their kind measured)"
        )
    which = f" ({', '.join(figure_ids)})" if figure_ids else ""
    remade = sum(bool(r.get("remake")) for r in pending)
    return (
        f"{profile.name}{which}: {len(rows)} runs: "
        + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
        + (
            f" ({remade} committed pretraining{'s' * (remade != 1)} to train again here: fine-tunings still to make "
            "load snapshots, which the store does not keep)"
            if remade
            else ""
        )
        + (
            f". About {_duration(left)} left at {jobs} runs at a time, from the frames per second of the "
            f"runs made in this build (done, running or stopped part-way), else of those committed"
            + ("" if measured else " (none yet: the profile's estimate)")
            + (f"; not measured yet: {'; '.join(guesses)}" if guesses else "")
            + "."
            if left
            else "."
        )
    )


def status(profile: Profile, build: str, jobs: int | None = None, figure_ids=None) -> tuple[list[dict], str]:
    """Every run of the profile (or of the figures named) with its state (`survey`), and a one-paragraph
    summary with the estimated time left (sized by every finished or running run, the figures' or not)."""
    rows, elsewhere = survey(profile, build, figure_ids)
    return rows, summary_of(profile, rows, elsewhere, jobs or os.cpu_count() or 1, figure_ids)


def interim_finals(rows: list[dict]) -> pd.DataFrame:
    """The final return of the fine-tunings done (stale ones left out: other code or settings made them),
    task by method, as the mean over the seeds done and their count: a look at a long run on its way, not a
    result (a figure's make checks every run it needs and reads them with their provenance)."""
    done = pd.DataFrame([r for r in rows if r["state"] == "done" and "final" in r], columns=["task", "column", "final"])
    if done.empty:
        return done
    table = done.groupby(["task", "column"])["final"].agg(["mean", "count"])
    cells = table.apply(lambda r: f"{r['mean']:.0f} ({r['count']:.0f})", axis=1).unstack("column").fillna("")
    cells.columns.name, cells.index.name = None, None
    return cells


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build")
    ap.add_argument("--jobs", type=int, default=None, help="runs at a time (default: the cores)")
    ap.add_argument("--figures", nargs="*", default=None, help="only the runs of these figures (default: all)")
    args = ap.parse_args(argv)
    jobs = args.jobs or os.cpu_count() or 1
    try:
        profile = get_profile(args.profile)
        rows, elsewhere = survey(profile, args.build, args.figures or None)
    except ValueError as e:  # an unknown profile or figure, or a damaged committed run (store.DamagedRecord)
        sys.exit(f"error: {e}")
    for r in rows:
        extra = ""
        if r["state"] in ("running", "interrupted") and r.get("frame") is not None:
            extra = f"  frame {r['frame']:,}/{r['frames']:,}"
        if r["state"] == "running":
            extra += f"  ({r['by']})" + (f"  {r['fps']:.0f} fps now" if r.get("fps") else "")
        if r["state"] == "interrupted" and r.get("fps"):
            extra += f"  ({r['fps']:.0f} fps before it stopped)"
        if r["state"] in FINISHED and r.get("fps"):
            extra = f"  {r['fps']:.0f} fps"
        if r.get("remake"):
            again = r.get("built") in ("running", "interrupted")  # already being made again, or still to
            extra += f"  ({r['remake']})" if again else f"  (to train again here first: {r['remake']})"
        if r.get("making_here"):
            extra += f"  ({r['making_here']})"
        if "final" in r:
            extra += f"  final return {r['final']:.1f} at frame {r['final_frame']:,}"
        if r["state"] == "stale":
            extra = f"  ({r['why']})"
        print(f"{r['state']:<12} {r['run']}{extra}")
    print(summary_of(profile, rows, elsewhere, jobs, args.figures or None))
    unkept = sum(r["state"] == "done" for r in rows)
    if unkept:
        print(
            f"{unkept} runs done in {args.build} are not in the results store: make keep PROFILE={profile.name} puts them there"
        )
    figures = by_figure(profile, rows, args.figures or None, jobs, elsewhere)
    width = max(len(f["figure"]) for f in figures)
    print("\nBy figure, the runs it needs (each drawn once all are done):")
    for f in figures:
        draws = f"make {f['figure']} PROFILE={profile.name} draws it"
        if not f["runs"]:
            line = f"no runs: {draws}"
        elif f["done"] < f["runs"]:
            line = f"{f['done']} of {f['runs']} done" + (f" ({f['committed']} committed)" if f["committed"] else "")
            line += f"; about {_duration(f['left_s'])} of its runs left at {jobs} at a time"
        else:
            line = f"{f['done']} of {f['runs']} done ({f['committed']} committed): {draws}"
        print(f"  {f['figure']:<{width}}  {line}")
    finals = interim_finals(rows)
    if not finals.empty:
        print(
            "\nFinal returns of the fine-tunings done, mean (seeds done): a look on the way, not a result "
            f"(make the figure for that)\n{finals.to_string()}"
        )


if __name__ == "__main__":
    main()
