"""`make import`: the finished runs of another build folder (a clone's long run) copied into this one, each only
if it is current here: made with this checkout's code and settings, and from the same pretraining snapshot."""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from pathlib import Path

from . import experiments, launch, paths, status
from .config import Profile, get_profile
from .runs import target

# Not carried: a run's checkpoints (a done run has none; an interrupted one is not imported), its lock, a
# notebook being executed, and its fingerprint file, which this checkout's DAG writes for itself.
LEFT_BEHIND = ("checkpoints", ".*.lock", "*.tmp.ipynb", paths.fingerprint_file(".").name)


def _loaded_elsewhere(run, source: Path, build: Path, profile: Profile) -> str | None:
    """What `run` (done in `source`) needs that `build` does not have as the run loaded it: the name of a
    pretraining whose snapshot here is not the one whose digest the run's run.json records; else None."""
    if not run.needs():
        return None
    info = run.folder(source, profile) / "run.json"
    loaded = json.loads(info.read_text()).get("snapshot_sha256") if info.exists() else None
    for need in run.needs():
        snapshot = need.snapshot(build, profile, run.snapshot_frame)
        if not (loaded and snapshot.exists() and hashlib.sha256(snapshot.read_bytes()).hexdigest() == loaded):
            return need.name
    return None


def _replace(source: Path, folder: Path, tgt: Path) -> None:
    """`folder`'s run replaced by `source`'s: what a stale or interrupted run left here removed (not the
    fingerprint file or the lock), then the copy, its executed notebook last: a copy cut short is no done run."""
    keep = {paths.fingerprint_file(folder).name, launch.lock_path(tgt).name}
    folder.mkdir(parents=True, exist_ok=True)
    for p in folder.iterdir():
        if p.name in keep:
            continue
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    skip = shutil.ignore_patterns(*LEFT_BEHIND, tgt.name)
    # copied, not dated as there: a run imported is newer than what it needs (pretrainings go first), and
    # a run here made from an older pretraining that an import replaces shows as made before it, so stale
    shutil.copytree(source, folder, ignore=skip, dirs_exist_ok=True, copy_function=shutil.copy)
    shutil.copy(source / tgt.name, tgt)


def import_runs(profile: Profile, source: Path, build: Path, figure_ids=None) -> list[dict]:
    """Copy into `build` every run of the profile (or of the figures named) that is done in `source` and not
    here; one row per run with what happened ('imported', 'here already', 'left' with why, 'not made there')."""
    there = {r["run"]: r for r in status.status(profile, str(source), figure_ids=figure_ids)[0]}
    here = {r["run"]: r for r in status.status(profile, str(build), figure_ids=figure_ids)[0]}
    rows = []
    for run in sorted(experiments.all_runs(profile, figure_ids), key=lambda r: bool(r.needs())):
        src, dst = there[run.name], here[run.name]
        row = dict(run=run.name, action="left")
        if src["state"] == "missing":
            row.update(action="not made there")
        elif src["state"] == "stale":
            row["why"] = f"stale there: {src['why']}"
        elif src["state"] != "done":
            at = f" at frame {src['frame']:,}" if src.get("frame") is not None else ""
            row["why"] = f"not finished there ({src['state']}{at})"
        elif dst["state"] == "done":
            row.update(action="here already")
        elif dst["state"] == "running":
            row["why"] = f"being written here ({dst['by']})"
        else:
            other = _loaded_elsewhere(run, source, build, profile)
            if other:
                row["why"] = f"trained from a snapshot of {other} that is not the one here"
            else:
                tgt = target(run, build, profile)
                try:
                    with launch.locked(tgt):
                        _replace(run.folder(source, profile), run.folder(build, profile), tgt)
                except launch.Busy as busy:
                    row["why"] = f"being written here ({busy.who})"
                else:
                    row.update(action="imported")
        rows.append(row)
    return rows


def check_source(profile: Profile, source: Path, build: Path) -> None:
    """A clear error, before anything is copied, if `source` is no build folder with the profile's runs."""
    if not (source / profile.name).is_dir():
        hint = ""
        if source.name == profile.name and source.is_dir():
            hint = f"; give the build folder that holds it: FROM={source.parent}"
        elif source.is_dir():
            found = sorted(p.name for p in source.iterdir() if p.is_dir())
            hint = f"; it holds {', '.join(found) or 'nothing'}"
        raise ValueError(f"FROM={source} has no {profile.name} runs (no folder {source / profile.name}){hint}")
    if source.resolve() == build.resolve():
        raise ValueError(f"FROM={source} is this build folder (BUILD={build}): nothing to import")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build", type=Path)
    ap.add_argument("--from", dest="source", required=True, type=Path, help="the build folder to import from")
    ap.add_argument("--figures", nargs="*", default=None, help="only the runs of these figures (default: all)")
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
        check_source(profile, args.source, args.build)
        rows = import_runs(profile, args.source, args.build, args.figures or None)
    except ValueError as e:
        print(f"error: {e}; nothing was imported", file=sys.stderr)
        return 2
    for r in rows:
        if r["action"] in ("imported", "left"):
            print(f"{r['action']:<9} {r['run']}" + (f": {r['why']}" if "why" in r else ""))
    counts = {a: sum(r["action"] == a for r in rows) for a in ("imported", "here already", "left", "not made there")}
    print(f"{len(rows)} runs from {args.source}: " + ", ".join(f"{n} {a}" for a, n in counts.items() if n) + ".")
    figure_rows = status.status(profile, str(args.build), figure_ids=args.figures or None)[0]
    ready = [
        f["figure"] for f in status.by_figure(profile, figure_rows, args.figures or None) if f["done"] == f["runs"] > 0
    ]
    if counts["imported"] and ready:
        print(f"Every run done here for: {' '.join(ready)} (make <figure> PROFILE={profile.name} draws it).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
