"""`make import`: the finished runs of another build folder (a clone's long run) copied into this one, each only
if it is current here: made with this checkout's code and settings, and from the same pretraining snapshot."""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from pathlib import Path

from . import experiments, launch, paths, runs, status
from .config import Profile, get_profile

# Not carried: a run's checkpoints (a done run has none; an interrupted one is not imported), its lock, a
# notebook or table being written (their temporary files), and its fingerprint file, which this checkout's
# DAG writes for itself.
LEFT_BEHIND = ("checkpoints", ".*.lock", "*.tmp.ipynb", ".*.tmp", paths.fingerprint_file(".").name)


class Left(Exception):
    """A run not imported: why."""


def _check_loaded_here(run, source: Path, build: Path, profile: Profile) -> None:
    """Left unless what `run` (done in `source`) needs is done here, with the snapshot it loaded (by the digest
    its run.json records)."""
    if not run.needs():
        return
    info = run.folder(source, profile) / "run.json"
    loaded = json.loads(info.read_text()).get("snapshot_sha256") if info.exists() else None
    if not loaded:
        raise Left("its run.json records no digest of the snapshot it loaded")
    for need in run.needs():
        snapshot = need.snapshot(build, profile, run.snapshot_frame)
        if not (runs.made(need, build, profile) and runs.target(need, build, profile).exists()):
            raise Left(f"{need.name} is not done here")
        if hashlib.sha256(snapshot.read_bytes()).hexdigest() != loaded:
            raise Left(f"trained from a snapshot of {need.name} that is not the one here")


def _dependents(run, profile: Profile) -> list:
    return [r for r in experiments.all_runs(profile) if any(n.name == run.name for n in r.needs())]


def _stamp(run, build: Path, profile: Profile) -> tuple:
    """What changes when the run is written again: its record's and executed notebook's size and date."""
    files = (paths.made_with_file(run.folder(build, profile)), runs.target(run, build, profile))
    return tuple((f.stat().st_size, f.stat().st_mtime_ns) if f.exists() else None for f in files)


def _replace(run, source: Path, build: Path, profile: Profile) -> None:
    """The run here replaced by `source`'s, under its lock here: what a stale or interrupted run left removed
    (not its fingerprint file or lock), then the copy, its record and executed notebook last, so that a copy
    cut short is no done run; Left if the run was made here meanwhile or changes in `source` during the copy."""
    folder, tgt, there = run.folder(build, profile), runs.target(run, build, profile), run.folder(source, profile)
    record = paths.made_with_file(folder)
    with launch.locked(tgt):
        if (
            tgt.exists()
            and record.exists()
            and json.loads(record.read_text()).get("digest") == run.fingerprint(profile)["digest"]
        ):
            raise Left("made here meanwhile")
        for d in _dependents(run, profile):
            if launch.holder(runs.target(d, build, profile)):
                raise Left(f"{d.name}, which loads its snapshot, is being written here")
        before = _stamp(run, source, profile)
        if launch.holder(runs.target(run, source, profile)):
            raise Left("being written there again")
        keep = {paths.fingerprint_file(folder).name, launch.lock_path(tgt).name}
        for p in folder.iterdir():
            if p.name not in keep:
                shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        skip = shutil.ignore_patterns(*LEFT_BEHIND, record.name, tgt.name)
        # copied, not dated as there: an imported run is newer than what it needs (pretrainings go first); but
        # run.json keeps its date, the run's finish as the provenance tables give it (make never reads it)
        shutil.copytree(there, folder, ignore=skip, dirs_exist_ok=True, copy_function=shutil.copy)
        if (there / "run.json").exists():
            shutil.copystat(there / "run.json", folder / "run.json")
        shutil.copy(paths.made_with_file(there), record)
        shutil.copy(runs.target(run, source, profile), tgt)
        if _stamp(run, source, profile) != before or launch.holder(runs.target(run, source, profile)):
            tgt.unlink()
            record.unlink()
            raise Left("written there again during the copy")


def import_runs(profile: Profile, source: Path, build: Path, figure_ids=None) -> list[dict]:
    """Copy into `build` every run of the profile (or of the figures named) that is done in `source` and not
    here; one row per run with what happened ('imported', 'here already', 'left' with why, 'not made there')."""
    there = {r["run"]: r for r in status.status(profile, str(source), figure_ids=figure_ids)[0]}
    here = {r["run"]: r for r in status.status(profile, str(build), figure_ids=figure_ids)[0]}
    rows = []
    for run in sorted(experiments.all_runs(profile, figure_ids), key=lambda r: bool(r.needs())):
        src, dst = there[run.name], here[run.name]
        row = dict(run=run.name, action="left")
        try:
            if src["state"] == "missing":
                row.update(action="not made there")
            elif src["state"] == "stale":
                raise Left(f"stale there: {src['why']}")
            elif src["state"] != "done":
                at = f" at frame {src['frame']:,}" if src.get("frame") is not None else ""
                raise Left(f"not finished there ({src['state']}{at})")
            elif dst["state"] == "done":
                row.update(action="here already")
            elif dst["state"] == "running":
                raise Left(f"being written here ({dst['by']})")
            else:
                _check_loaded_here(run, source, build, profile)
                _replace(run, source, build, profile)
                row.update(action="imported")
        except Left as why:
            row["why"] = str(why)
        except launch.Busy as busy:
            row["why"] = f"being written here ({busy.who})"
        except (OSError, ValueError) as e:  # a file that went, could not be copied or read: this run only
            row["why"] = f"copy failed: {e}"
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
    if (source / profile.name).resolve() == (build / profile.name).resolve():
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
