"""`make assemble`: Table A.1 and figure 4.4 drawn from Table A.1's twelve published task parts, every run of each
part checked current here, for a 12-task run that no single build folder lived to hold whole."""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd

from . import experiments, plots
from .config import Profile, get_profile
from .envs import TASKS
from .results import read_exactly
from .runs import PretrainRun

ASSEMBLED = ("table-A.1", "figure-4.4")
PARTS = tuple(f"table-A.1-{t}" for t in TASKS)
# What `normalised_finals` adds to a run's final row; read back, a part's finals are the eval rows they came from.
_ADDED = ["domain", "expert", "normalised"]
_KEY = ["profile", "task", "method", "seed", "snapshot_frame", "frame"]  # one run's final, at its last frame
# What tells one making of a run from another in provenance rows (not `finished`: an import redates a run)
MAKING = ["run", "commit", "made_with", "machine", "wall_min", "fps", "snapshots"]


def published(figure_id: str, suffix: str, profile: Profile, folder: Path) -> Path:
    """Where `make publish` puts a figure's file: `table-A.1-walker_run_normalised.csv` as
    `table-A.1-walker_run_normalised_medium.csv`."""
    name = f"{figure_id}{suffix}"
    stem, ext = name.rsplit(".", 1)
    return folder / f"{stem}_{profile.name}.{ext}"


def unpublished(profile: Profile, folder: Path) -> list[str]:
    """The parts not published at `profile` in `folder`, or published but not current here (what `assemble`
    would refuse), in the registry's order: a long run's next goals."""

    def current(part: str) -> bool:
        try:
            _part(part, profile, folder)
        except ValueError:
            return False
        return all(published(part, s, profile, folder).exists() for s in experiments.get_figure(part).outputs)

    return [p for p in PARTS if not current(p)]


def some(names: list[str], shown: int = 4) -> str:
    return ", ".join(names[:shown]) + (f" and {len(names) - shown} more" if len(names) > shown else "")


def not_current(recorded: pd.DataFrame, digests: dict[str, str]) -> list[str]:
    """Of the runs in `digests` (each run's fingerprint digest here), those whose published provenance
    (`recorded`, by run) does not say they were done with this checkout's code and settings: absent, not
    done, or made with another digest."""
    return [
        run
        for run, digest in digests.items()
        if run not in recorded.index or recorded.loc[run, "state"] != "done" or recorded.loc[run, "made_with"] != digest
    ]


class NotPublished(ValueError):
    """A part with no finals or provenance in the folder: named with the others so, in one sentence."""

    def __init__(self, figure_id: str, missing: list[str], needed: int):
        super().__init__(figure_id if len(missing) == needed else f"{figure_id} (no {', '.join(missing)})")


def _part(figure_id: str, profile: Profile, folder: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A published part's finals and provenance, or a ValueError naming what is missing or not current here."""
    fig = experiments.get_figure(figure_id)
    files = [published(figure_id, s, profile, folder) for s in ("_normalised.csv", "_provenance.csv")]
    missing = [f.name for f in files if not f.exists()]
    if missing:
        raise NotPublished(figure_id, missing, len(files))
    name, again = f"{figure_id}_{profile.name}", f"make {figure_id} publish PROFILE={profile.name}"
    finals = read_exactly(files[0])  # each float the double it was written from, as a table drawn from the runs
    provenance = pd.read_csv(files[1], dtype=str, keep_default_na=False)  # as written: commits, digests as text
    needed = (finals, [*_KEY, "episode_return", *_ADDED]), (provenance, ["run", "state", "made_with", "snapshots"])
    for table, columns in needed:
        lacking = [c for c in columns if c not in table]
        if lacking:
            raise ValueError(f"{name} has no column {', '.join(lacking)} (published by older code?); {again}")
    runs = fig.runs(profile)
    every = experiments.with_needs(runs)
    if provenance["run"].duplicated().any():
        raise ValueError(f"{name}'s provenance lists a run twice; {again}")
    recorded = provenance.set_index("run")
    stale = not_current(recorded, {r.name: r.fingerprint(profile)["digest"] for r in every})
    if stale:
        raise ValueError(
            f"{name}: {len(stale)} of its {len(every)} runs were not done with this checkout's code and settings "
            f"(or are not in its provenance): {some(stale)}. Those runs must be made again here (make "
            f"{figure_id} PROFILE={profile.name}) and the part published again"
        )
    unhashed = [
        r.name
        for r in every
        if isinstance(r, PretrainRun) and not re.fullmatch("[0-9a-f]{16}", recorded.loc[r.name, "snapshots"])
    ]
    if unhashed:
        raise ValueError(f"{name}'s provenance has no snapshot digest for {some(unhashed)}; {again}")
    have = list(finals[_KEY].itertuples(index=False, name=None))
    want = {(profile.name, r.task, r.method, r.seed, r.snapshot_frame, r.budget) for r in runs}
    if len(have) != len(set(have)) or set(have) != want:
        raise ValueError(
            f"{name}'s finals are not its runs' finals, one each: {len(want - set(have))} missing, "
            f"{len(set(have) - want)} not its own, {len(have) - len(set(have))} twice; {again}"
        )
    return finals.drop(columns=_ADDED), recorded.loc[[r.name for r in every]].reset_index()


def pretrainings_note(provenance: pd.DataFrame) -> str:
    """What the assembled caption says of pretrainings made more than once (each part's session may pretrain
    its domain again, from nothing): whether their snapshots were byte-identical each time, or replicates."""
    made = provenance.groupby("run", sort=False)["snapshots"].agg(["size", "nunique"])
    again = made[made["size"] > 1]
    if again.empty:
        return ""
    differ = list(again.index[again["nunique"] > 1])
    said = [f"{len(again) - len(differ)} with byte-identical snapshots each time"] if len(differ) < len(again) else []
    if differ:
        said.append(f"{len(differ)} with snapshots that differ between parts, replicates, not copies ({some(differ)})")
    return f"; {len(again)} pretraining{'s' * (len(again) != 1)} made again for other parts: {', '.join(said)}"


def time_note(provenance: pd.DataFrame) -> str:
    """What the assembled caption says of the whole target's cost, from its runs' makings (a pretraining made
    again counted each time): one core's time in all, and frames per second a run; nothing if none was timed."""
    if not {"wall_min", "frames"} <= set(provenance):  # no run with a run.json: none timed
        return ""
    wall_min, frames = (pd.to_numeric(provenance[c], errors="coerce") for c in ("wall_min", "frames"))
    timed = (wall_min > 0) & frames.notna()
    if not timed.any():
        return ""
    minutes, frames_in_all = wall_min[timed].sum(), frames[timed].sum()
    hours, fps = minutes / 60, frames_in_all / (minutes * 60)
    untimed = f"; {(~timed).sum()} without a recorded time" if not timed.all() else ""
    return (
        f"; its {timed.sum()} makings of runs took {hours:.1f} h of one core in all ({frames_in_all:,.0f} "
        f"frames, {fps:.0f} frames per second a run{untimed}), {hours / 2:.1f} h two at a time"
    )


def assemble(profile: Profile, folder: Path = Path("figures")) -> list[Path]:
    """Table A.1 and figure 4.4 of `profile`, drawn by their own code from the finals of the twelve published
    parts, into `folder` under their published names; every part is checked first, and both are drawn before
    either is written, so nothing is written unless all twelve parts are published and current here. Returns
    the files written."""
    parts, absent, problems = [], [], []
    for part in PARTS:  # every part's problem named at once
        try:
            parts.append(_part(part, profile, folder))
        except NotPublished as e:
            absent.append(str(e))
        except ValueError as e:
            problems.append(str(e))
    if absent:
        p = profile.name
        problems.insert(
            0,
            f"{len(absent)} of the {len(PARTS)} parts are not published at {p} in {folder}: {', '.join(absent)}; "
            f"for each, once its runs are done (make status PROFILE={p} FIGURES=<part>): make <part> PROFILE={p}, "
            f"then make publish PROFILE={p}",
        )
    if problems:
        raise ValueError("; ".join(problems))
    curves = pd.concat([f for f, _ in parts], ignore_index=True)
    # a domain's pretrainings are in each of its parts' provenance: once where alike, every time where remade
    made = pd.concat([p for _, p in parts], ignore_index=True)
    made = made.drop_duplicates([c for c in MAKING if c in made])
    by_run = made.set_index("run")
    note = pretrainings_note(made) + time_note(made)
    in_parts = {r for p in PARTS for r in experiments.get_figure_runs(p, profile)}
    drawn = []
    with tempfile.TemporaryDirectory() as tmp:
        for figure_id in ASSEMBLED:
            fig = experiments.get_figure(figure_id)
            runs = fig.runs(profile)
            assert set(runs) == in_parts, figure_id
            data = plots.FigureInputs(
                figure_id=fig.id,
                title=fig.title,
                profile=profile,
                description=f"{experiments.describe(profile, runs)}; assembled from Table A.1's {len(PARTS)} "
                f"published parts, table-A.1-<task>{note}",
                curves=curves,
                zero_shot=pd.DataFrame(),
                methods=list(dict.fromkeys(r.method for r in runs)),
                provenance=by_run.loc[[r.name for r in experiments.with_needs(runs)]].reset_index(),  # a build's order
            )
            drawn += [
                (f, published(figure_id, f.name[len(figure_id) :], profile, folder)) for f in fig.draw(data, Path(tmp))
            ]
        for f, dest in drawn:  # beside its destination first, then renamed: a copy cut short replaces nothing
            partial = dest.with_name(f".{dest.name}.tmp")
            shutil.copyfile(f, partial)
            partial.replace(dest)
    return [dest for _, dest in drawn]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--published", default="figures", help="the folder of published figures (default: figures)")
    ap.add_argument("--unpublished", action="store_true", help="only list the parts not yet published, and exit")
    args = ap.parse_args(argv)
    folder = Path(args.published)
    try:
        profile = get_profile(args.profile)
        if profile.name == "tiny":
            raise ValueError("the tiny profile is not published, so it has no parts to assemble")
        if args.unpublished:
            print(" ".join(unpublished(profile, folder)))
            return 0
        before = {f.name for f in folder.glob(f"*_{profile.name}.*")}
        written = assemble(profile, folder)
    except (ValueError, OSError) as e:
        print(f"error: nothing assembled: {e}", file=sys.stderr)
        return 1
    print(
        f"assembled {', '.join(ASSEMBLED)} at {profile.name} from Table A.1's {len(PARTS)} parts: {len(written)} files"
    )
    for f in written:
        print(f"  {f}" + (" (replaced the one published before)" if f.name in before else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
