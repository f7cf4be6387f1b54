"""`make publish`: a profile's current figures copied from the build into figures/<profile>/, each file by its name."""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from paperlib.experiment.profiles import Profile, get_profile
from paperlib.pipeline import paths, store
from paperlib.reporting import registry
from paperlib.reporting.registry import Figure

REPRODUCIBILITY = ("_reproducibility.csv", "_reproducibility.md")  # `make reproducibility`'s report, if made


def report_page(build, profile: Profile) -> Path:
    """`make report`'s page, published as figures/<profile>/report.html."""
    return Path(build) / profile.name / "report" / "index.html"


def drawn_files(fig: Figure, build, profile: Profile) -> dict[str, Path]:
    """A figure's files in the build, by suffix: its outputs and its reproducibility report, those that exist."""
    folder = paths.figures_dir(build, profile.name)
    files = {s: folder / f"{fig.id}{s}" for s in (*fig.outputs, *REPRODUCIBILITY)}
    return {s: f for s, f in files.items() if f.exists()}


def _newer(a: Path, b: Path) -> bool:
    """Whether `a` exists and was written after `b` (make's test)."""
    return a.exists() and a.stat().st_mtime > b.stat().st_mtime


def publish(
    profile: Profile, build, is_current: Callable[[Figure], bool], root: Path = store.REPOSITORY, log=print
) -> list[Path]:
    """Copy every figure drawn in `build` into `root`'s figures/<profile>/ (a part's into parts/), and the report
    page. Each check runs before anything is copied, so a refusal leaves figures/ as it was: a figure drawn
    only in part, or not current (`is_current`: make's word), a reproducibility report older than its figure,
    a report page older than a figure. A published reproducibility report of a figure published without one
    is removed: it compared another drawing. Returns the files written."""
    build = Path(build)
    copies, stale, outdated = [], [], []
    for fig in registry.FIGURES.values():
        drawn = drawn_files(fig, build, profile)
        if not drawn:
            continue
        if not is_current(fig):
            stale.append(fig.id)
            continue
        missing = [f"{fig.id}{s}" for s in fig.outputs if s not in drawn]
        if missing:
            raise ValueError(f"{fig.id} is drawn only in part, {', '.join(missing)} missing: make {fig.id} again")
        target = fig.target(build, profile)
        for s in REPRODUCIBILITY:
            if s in drawn and _newer(target, drawn[s]):
                raise ValueError(
                    f"{fig.id}{s} is older than {fig.id}; make reproducibility PROFILE={profile.name} FIGURE={fig.id}"
                )
        copies += [(path, root / fig.published(profile.name, s)) for s, path in drawn.items()]
        outdated += [(fig.id, root / fig.published(profile.name, s)) for s in REPRODUCIBILITY if s not in drawn]
    if stale:
        ids = " ".join(stale)
        raise ValueError(
            f"not current: {ids} (a run missing, unfinished, or made with other code or settings, or the figure "
            f"older than its runs). Make them first: make {ids} PROFILE={profile.name} "
            f"(make status PROFILE={profile.name} lists the runs)"
        )
    page = report_page(build, profile)
    if page.exists():  # the page quotes every figure and reproducibility report: it must postdate each
        folder = paths.figures_dir(build, profile.name)
        for fig in registry.FIGURES.values():
            target = fig.target(build, profile)
            for later in (target, folder / f"{fig.id}_reproducibility.md"):
                if _newer(later, page):
                    name = fig.id if later == target else later.name
                    raise ValueError(f"the report page is older than {name}; make report PROFILE={profile.name}")
        copies.append((page, root / "figures" / profile.name / "report.html"))
    for source, destination in copies:
        destination.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, destination)
    for fig_id, old in [(i, f) for i, f in outdated if f.exists()]:
        old.unlink()
        log(
            f"removed {old.relative_to(root)}: it compared an earlier drawing of {fig_id} "
            f"(make reproducibility PROFILE={profile.name} FIGURE={fig_id} compares this one)"
        )
    return [d for _, d in copies]


def made_by_make(build, profile: Profile, make: str = "make") -> Callable[[Figure], bool]:
    """make's own word on a figure: `make -q` on its target (every run done with this checkout's code and
    settings, and the figure drawn since). Serial: a sub-process cannot share the parent make's job slots."""
    flags = [w for w in os.environ.get("MAKEFLAGS", "").split() if not w.startswith(("-j", "--jobserver"))]
    env = {**os.environ, "MAKEFLAGS": " ".join(flags)}

    def is_current(fig: Figure) -> bool:
        cmd = [
            make,
            "-q",
            "--no-print-directory",
            str(fig.target(build, profile)),
            f"PROFILE={profile.name}",
            f"BUILD={build}",
        ]
        r = subprocess.run(cmd, cwd=store.REPOSITORY, env=env, capture_output=True, text=True)
        if r.returncode not in (0, 1):
            raise ValueError(f"make -q {fig.id} failed: {(r.stderr or r.stdout).strip()[-2000:]}")
        return r.returncode == 0

    return is_current


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build")
    ap.add_argument("--make", default="make", help="the make that judges a figure current")
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
        if profile.name == "tiny":
            raise ValueError("the tiny profile is not published: its runs are too short to mean anything")
        written = publish(profile, args.build, made_by_make(args.build, profile, args.make))
    except ValueError as e:
        print(f"error: nothing published: {e}", file=sys.stderr)
        return 1
    print(f"published {len(written)} files of {profile.name} into figures/{profile.name}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
