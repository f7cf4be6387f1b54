"""`make assemble`: Table A.1 and figure 4.4 drawn from Table A.1's published domain parts, every run of each
part checked current here, for a 12-task run that no single build folder lived to hold whole."""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd

from . import experiments, plots
from .config import Profile, get_profile
from .envs import DOMAINS

ASSEMBLED = ("table-A.1", "figure-4.4")
PARTS = tuple(f"table-A.1-{d}" for d in DOMAINS)
# What `normalised_finals` adds to a run's final row; read back, a part's finals are the eval rows they came from.
_ADDED = ["domain", "expert", "normalised"]


def published(figure_id: str, suffix: str, profile: Profile, folder: Path) -> Path:
    """Where `make publish` puts a figure's file: `table-A.1-walker_normalised.csv` as
    `table-A.1-walker_normalised_medium.csv`."""
    name = f"{figure_id}{suffix}"
    stem, ext = name.rsplit(".", 1)
    return folder / f"{stem}_{profile.name}.{ext}"


def _some(names: list[str], shown: int = 4) -> str:
    return ", ".join(names[:shown]) + (f" and {len(names) - shown} more" if len(names) > shown else "")


def _part(figure_id: str, profile: Profile, folder: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A published part's finals and provenance, or a ValueError naming what is missing or not current here."""
    fig = experiments.get_figure(figure_id)
    files = [published(figure_id, s, profile, folder) for s in ("_normalised.csv", "_provenance.csv")]
    missing = [f.name for f in files if not f.exists()]
    if missing:
        raise ValueError(
            f"{figure_id} is not published at {profile.name} in {folder} (no {', '.join(missing)}): make "
            f"{figure_id} PROFILE={profile.name}, then make publish PROFILE={profile.name}, once its runs are done"
        )
    finals, provenance = (pd.read_csv(f) for f in files)
    runs = fig.runs(profile)
    every = list(dict.fromkeys([n for r in runs for n in r.needs()] + runs))
    recorded = dict(zip(provenance["run"], provenance["made_with"])) if "made_with" in provenance else {}
    stale = [r.name for r in every if recorded.get(r.name) != r.fingerprint(profile)["digest"]]
    if stale:
        raise ValueError(
            f"{figure_id}_{profile.name}: {len(stale)} of its {len(every)} runs were not made with this "
            f"checkout's code and settings (or are not in its provenance): {_some(stale)}. Those runs must be "
            f"made again here (make {figure_id} PROFILE={profile.name}) and the part published again"
        )
    have = set(zip(finals["task"], finals["method"], finals["seed"], finals["frame"]))
    want = {(r.task, r.method, r.seed, r.budget) for r in runs}
    if have != want:
        raise ValueError(
            f"{figure_id}_{profile.name}'s finals are not its runs' finals: {len(want - have)} missing, "
            f"{len(have - want)} not its own; publish it again (make {figure_id} publish PROFILE={profile.name})"
        )
    return finals.drop(columns=_ADDED), provenance


def assemble(profile: Profile, folder: Path = Path("figures")) -> list[Path]:
    """Table A.1 and figure 4.4 of `profile`, drawn by their own code from the finals of the three published
    parts, into `folder` under their published names; every part is checked first, so nothing is written
    unless all three are published and current here. Returns the files written."""
    parts, problems = [], []
    for part in PARTS:  # every part's problem named at once
        try:
            parts.append(_part(part, profile, folder))
        except ValueError as e:
            problems.append(str(e))
    if problems:
        raise ValueError("; ".join(problems))
    curves = pd.concat([f for f, _ in parts], ignore_index=True)
    provenance = pd.concat([p for _, p in parts], ignore_index=True)
    drawn = []
    with tempfile.TemporaryDirectory() as tmp:  # both drawn before either is copied: none or all of them
        for figure_id in ASSEMBLED:
            fig = experiments.get_figure(figure_id)
            runs = fig.runs(profile)
            data = plots.FigureInputs(
                figure_id=fig.id,
                title=fig.title,
                profile=profile,
                description=f"{experiments.describe(profile, runs)}; assembled from the published {', '.join(PARTS)}",
                curves=curves,
                zero_shot=pd.DataFrame(),
                methods=list(dict.fromkeys(r.method for r in runs)),
                provenance=provenance,
            )
            drawn += [
                (f, published(figure_id, f.name[len(figure_id) :], profile, folder)) for f in fig.draw(data, Path(tmp))
            ]
        for f, dest in drawn:
            shutil.copyfile(f, dest)
    written = [dest for _, dest in drawn]
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--published", default="figures", help="the folder of published figures (default: figures)")
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
        if profile.name == "tiny":
            raise ValueError("the tiny profile is not published, so it has no parts to assemble")
        written = assemble(profile, Path(args.published))
    except ValueError as e:
        print(f"error: nothing assembled: {e}", file=sys.stderr)
        return 1
    print(f"assembled {', '.join(ASSEMBLED)} at {profile.name} from {', '.join(PARTS)}: {len(written)} files")
    for f in written:
        print(f"  {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
