"""`make keep`: the finished runs of a build folder written into the results store, ready to commit."""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path

from . import experiments, store
from .config import Profile, get_profile
from .runs import build_folder


def seeds_in(profile: Profile, build) -> tuple[int, ...]:
    """The profile's seeds and those of every run folder in `build` (a long run may make seeds beyond the
    profile's: a run's seed is its own, the profile's seeds choose what figures draw)."""
    found = {
        int(m.group(1))
        for f in (Path(build) / profile.name).rglob("seed*")
        if (m := re.fullmatch(r"seed(\d+)", f.name))
    }
    return tuple(sorted(found | set(profile.seeds)))


def keep_all(profile: Profile, build, log=print) -> dict[str, list]:
    """Every run of the profile that `build` holds finished, of any seed, into the store; the runs by what was
    done."""
    build = build_folder(build)
    if not (Path(build) / profile.name).is_dir():
        raise ValueError(f"{build} holds no runs of profile {profile.name} (no folder {Path(build) / profile.name})")
    done: dict[str, list] = {}
    for run in experiments.all_runs(dataclasses.replace(profile, seeds=seeds_in(profile, build))):
        if store.finished_in(run, build, profile):
            what = store.keep(run, build, profile)
            done.setdefault(what, []).append(run)
            if what != "already kept":
                state, why = store.state(run, profile)
                log(f"{what:<6} {run.name}" + ("" if state == "current" else f"  (not current here: {why})"))
    counts = ", ".join(f"{len(v)} {k}" for k, v in done.items()) or "no finished run"
    log(f"{build}: {counts}, into {store.root() / profile.name}" + (": commit it" if done.get("kept") else ""))
    return done


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build", help="the build folder whose finished runs to keep")
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
        if profile.name == "tiny" and store.root() == store.REPOSITORY / "results":
            raise ValueError(
                "the tiny profile's runs mean nothing and are never committed (RESULTS=<folder> for a test)"
            )
        keep_all(profile, args.build)
    except ValueError as e:
        print(f"error: nothing more kept: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
