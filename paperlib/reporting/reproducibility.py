"""`make reproducibility`: a figure's re-made eval curves against its published ones, run by run: identical
at every eval frame, or the first frame where they differ."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from paperlib.experiment.profiles import Profile, get_profile
from paperlib.pipeline import paths
from paperlib.pipeline.fingerprint import REPOSITORY
from paperlib.pipeline.outputs import read_exactly, write_table, write_text
from paperlib.reporting import registry

RUN_KEYS = ("task", "method", "seed", "snapshot_frame")  # those both tables have name one run
COMPARED = ("episode_return", "return_std", "episodes")  # what an evaluation measured (never its wall time)
REQUIRED = ("task", "method", "seed", "frame", "episode_return")  # without these there is nothing to compare
# Curves that part only in a value's last bits, a few units in the last place of a double, are one run with a
# statistic rounded otherwise (walker_run's `same` on two EPYC machines: eval returns bit-identical, return_std
# one or two units apart); a run that took another path parts by far more, and within an evaluation or two.
ROUNDING = 1e-12  # relative


@dataclasses.dataclass(frozen=True)
class KnownChange:
    """A deliberate change of what a method's runs measure: runs made before `commit` differ from runs made
    after it, and that is the change, not a failure to reproduce."""

    method: str
    commit: str
    what: str
    checked: str  # what was verified to be unchanged, and where


def known_changes() -> tuple[KnownChange, ...]:
    """The deliberate changes of what a method's runs measure, from paperlib/data/known_changes.csv."""
    with resources.files("paperlib").joinpath("data/known_changes.csv").open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    fields = [field.name for field in dataclasses.fields(KnownChange)]
    if rows and sorted(rows[0]) != sorted(fields):
        raise ValueError(f"known_changes.csv has columns {', '.join(rows[0])}; expected {', '.join(fields)}")
    return tuple(KnownChange(**{k: row[k].strip() for k in fields}) for row in rows)


KNOWN_CHANGES = known_changes()


def _check_table(t: pd.DataFrame, name: str, keys: list[str]) -> None:
    """A table to compare names each run's eval frame once, with the columns a comparison needs."""
    missing = [c for c in REQUIRED if c not in t.columns]
    if missing:
        raise ValueError(f"the {name} curves have no column {', '.join(missing)} (columns: {', '.join(t.columns)})")
    repeated = t[t.duplicated(keys + ["frame"], keep=False)]
    if len(repeated):
        r = repeated.iloc[0]
        raise ValueError(
            f"the {name} curves have {len(repeated)} rows that repeat a run's eval frame, e.g. "
            + ", ".join(f"{k}={r[k]}" for k in [*keys, "frame"])
        )


def _unequal(a: pd.Series, b: pd.Series, rtol: float = 0.0) -> pd.Series:
    """Where two columns measure otherwise: not bit for bit (rtol 0), or by more than `rtol` of the value; two
    missing values are the same measurement."""
    return pd.Series(~np.isclose(a.astype(float), b.astype(float), rtol=rtol, atol=0, equal_nan=True), a.index)


def compare_curves(published: pd.DataFrame, rebuilt: pd.DataFrame) -> pd.DataFrame:
    """One row per run of either table: 'identical' (the same eval frames, each measuring the same, bit for
    bit), 'rounding' (the same eval frames, each value within ROUNDING of the other, relatively: the first
    frame whose bits differ, its column and two values), 'differs' (the first frame that is in one table only
    or measures otherwise by more than rounding, the first such column and its two values), or 'only
    published' / 'only rebuilt'."""
    keys = [k for k in RUN_KEYS if k in published.columns and k in rebuilt.columns]
    values = [c for c in COMPARED if c in published.columns and c in rebuilt.columns]
    _check_table(published, "published", keys)
    _check_table(rebuilt, "re-made", keys)
    both = published[keys + ["frame"] + values].merge(
        rebuilt[keys + ["frame"] + values],
        on=keys + ["frame"],
        how="outer",
        suffixes=("_published", "_rebuilt"),
        indicator=True,
    )
    rows = []
    for run, g in both.groupby(keys, sort=True, dropna=False):  # a run with a missing key is still a run
        g = g.sort_values("frame")
        row = dict(zip(keys, run if isinstance(run, tuple) else (run,)))
        matched = g[g["_merge"] == "both"]
        if matched.empty:
            rows.append(dict(row, state="only published" if (g["_merge"] == "left_only").all() else "only rebuilt"))
            continue
        last = matched.iloc[-1]
        row.update(
            frames_compared=len(matched),
            final_frame=int(last["frame"]),
            published_final=last["episode_return_published"],
            rebuilt_final=last["episode_return_rebuilt"],
        )
        unequal = pd.DataFrame({c: _unequal(g[f"{c}_published"], g[f"{c}_rebuilt"]) for c in values})
        differs = (g["_merge"] != "both") | unequal.any(axis=1)
        if not differs.any():
            rows.append(dict(row, state="identical"))
            continue
        apart = pd.DataFrame({c: _unequal(g[f"{c}_published"], g[f"{c}_rebuilt"], ROUNDING) for c in values})
        rounding = not (g["_merge"] != "both").any() and not apart.any(axis=None)
        if not rounding:  # the first frame of a real difference, not of the rounding before it
            unequal, differs = apart, (g["_merge"] != "both") | apart.any(axis=1)
        first = g[differs].iloc[0]
        if first["_merge"] != "both":  # a frame one table has and the other not
            column, only_in = "frame", "published" if first["_merge"] == "left_only" else "rebuilt"
        else:
            column, only_in = unequal.columns[unequal.loc[first.name].to_numpy()][0], ""
        rows.append(
            dict(
                row,
                state="rounding" if rounding else "differs",
                first_frame=int(first["frame"]),
                only_in=only_in,
                column=column,
                published_value=first.get(f"{column}_published"),
                rebuilt_value=first.get(f"{column}_rebuilt"),
                max_return_difference=(matched["episode_return_published"] - matched["episode_return_rebuilt"])
                .abs()
                .max(),
            )
        )
    columns = [*keys, "state", "frames_compared", "first_frame", "only_in", "column", "published_value",
               "rebuilt_value", "max_return_difference", "final_frame", "published_final", "rebuilt_final"]  # fmt: skip
    out = pd.DataFrame(rows).reindex(columns=columns)
    out.attrs.update(run_keys=keys, compared=values)  # what the report says was compared
    return out


def _git(*args: str) -> str:
    r = subprocess.run(["git", "-C", str(REPOSITORY), *args], capture_output=True, text=True)
    if r.returncode:
        raise ValueError(f"git {' '.join(args)}: {r.stderr.strip()}")
    return r.stdout


def published_table(relative: str, revision: str) -> tuple[pd.DataFrame, str] | None:
    """A published file as committed at `revision` and the commit that last changed it there; None if
    it is not there."""
    try:
        text = _git("show", f"{revision}:{relative}")
    except ValueError:
        return None
    changed_in = _git("log", "-1", "--format=%h %cs", revision, "--", relative).strip()
    return read_exactly(io.StringIO(text)), changed_in


def _counted(provenance: pd.DataFrame | None, column: str) -> str:
    """'7370cd5053 (16 runs)': the values of a provenance column, with how many runs have each."""
    if provenance is None or column not in provenance.columns:
        return "not recorded"
    counts = provenance[column].astype(str).value_counts()
    return ", ".join(f"{c} ({n} runs)" for c, n in counts.items())


def report(
    figure_id: str,
    profile: Profile,
    revision: str,
    changed_in: str,
    comparison: pd.DataFrame,
    commits: dict,
    machines: dict,
    expected: dict | None = None,
    same_runs: list[str] | None = None,
) -> str:
    """The comparison in words: counts, then each run (a difference that a known change of its method explains
    says so: `expected`, method -> KnownChange), then what a difference at frame 0 means."""
    expected = expected or {}
    published = registry.get_figure(figure_id).published(profile.name, "_curves.csv")
    n_same = int((comparison["state"] == "identical").sum())
    compared = comparison.attrs.get("compared", list(COMPARED))
    left = [c for c in COMPARED if c not in compared]
    lines = [
        f"# {figure_id} at `{profile.name}`: re-made eval curves against the published ones",
        "",
        f"- Published: `{published}` as committed at `{revision}` (last changed in {changed_in}); "
        f"its runs' commits: {commits['published']}.",
        f"- Re-made: `{figure_id}_curves.csv` of this build; its runs' commits: {commits['rebuilt']}.",
        f"- Machines: published on {machines['published']}; re-made on {machines['rebuilt']}.",
        f"- Compared at each eval frame: {', '.join(compared)}"
        + (f"; not {', '.join(left)}, which one table lacks" if left else "")
        + f" (never wall time); a run is named by its {', '.join(comparison.attrs.get('run_keys', RUN_KEYS))}.",
        "- Training metrics (`metrics.csv`) are not published, so they are not compared here.",
        "",
        f"**{n_same} of {len(comparison)} runs identical** at every eval frame"
        + (
            f"; **{n_rounded} more equal to rounding**: every value within a relative {ROUNDING:g} of the other, "
            f"the same run with a statistic of it rounded otherwise in its last bits, not a replicate."
            if (n_rounded := int((comparison["state"] == "rounding").sum()))
            else "."
        ),
        "",
    ]
    if tuned := [r for r in same_runs or [] if r.startswith("finetune ")]:
        lines += [
            f"{len(tuned)} of these are the same runs on both sides (the same provenance row: not re-made), so "
            f"their comparison says nothing: {'; '.join(tuned)}.",
            "",
        ]
    for _, r in comparison.iterrows():
        run = f"{r['task']} {r['method']} seed {int(r['seed'])}"
        if r["state"] == "identical":
            lines.append(f"- {run}: identical at all {int(r['frames_compared'])} eval frames "
                         f"(final {r['rebuilt_final']:.1f} at frame {int(r['final_frame']):,})")  # fmt: skip
        elif r["state"] == "rounding":
            lines.append(
                f"- {run}: equal to rounding at all {int(r['frames_compared'])} eval frames: bits part from frame "
                f"{int(r['first_frame']):,}, in {r['column']} ({r['published_value']!r} published, "
                f"{r['rebuilt_value']!r} re-made); returns at most {r['max_return_difference']:.3g} apart (final "
                f"{r['rebuilt_final']:.1f} at frame {int(r['final_frame']):,})"
            )
        elif r["state"] == "differs" and r["only_in"]:
            side = "published" if r["only_in"] == "published" else "re-made"
            lines.append(f"- {run}: **frame {int(r['first_frame']):,} is in the {side} curves only** "
                         f"({int(r['frames_compared'])} frames in both)")  # fmt: skip
        elif r["state"] == "differs":
            lines.append(
                f"- {run}: **differs from frame {int(r['first_frame']):,}**, in {r['column']} "
                f"({r['published_value']!r} published, {r['rebuilt_value']!r} re-made); returns at most "
                f"{r['max_return_difference']:.3g} apart over the {int(r['frames_compared'])} frames; final "
                f"{r['published_final']:.1f} published, {r['rebuilt_final']:.1f} re-made"
                + (
                    f"; expected since {change.commit}: {change.what}; {change.checked}"
                    if (change := expected.get(r["method"]))
                    and r["first_frame"] == 0  # an evaluation change shows at 0
                    else ""
                )
            )
        else:
            lines.append(f"- {run}: {r['state']}")
    at_zero = comparison[(comparison["state"] == "differs") & (comparison["first_frame"] == 0)]
    if len(at_zero):
        unexplained = at_zero[~at_zero["method"].isin(list(expected))]
        lines += [
            "",
            "Frame 0 is evaluated before any update: a run that differs there differs in its evaluation or its "
            "initial networks, not in what it learned, or in the machine's arithmetic: one run's frame-0 return "
            "moves with the thread count and the CPU kernels torch dispatches to (`benchmarks/arithmetic.py`), "
            "so curves are bit-identical only between runs of one machine and thread count."
            + (
                f" {len(unexplained)} of the {len(at_zero)} runs that differ from frame 0 are of methods without a "
                f"known change ({', '.join(sorted(set(unexplained['method'])))}): for those, the machine's "
                "arithmetic, or a change this report does not know of."
                if len(unexplained)
                else ""
            ),
        ]
    return "\n".join(lines) + "\n"


def _changed_between(
    change: KnownChange, published: pd.DataFrame | None, rebuilt: pd.DataFrame | None, revision: str
) -> bool:
    """Whether the change's method's published runs were made before `change` and its re-made ones after it,
    by the commits their provenance rows name (without any: the revision published at, and this checkout).
    A commit this repository does not know counts as before."""

    def commits(provenance, otherwise: str) -> set[str]:
        if provenance is None or not {"commit", "run"} <= set(provenance.columns):
            return {otherwise}
        mine = provenance[provenance["run"].astype(str).str.contains(f" {change.method} ", regex=False)]
        found = {str(c).removesuffix("+dirty") for c in mine["commit"].dropna()}
        return found or {otherwise}

    return not any(_has(change.commit, c) for c in commits(published, revision)) and all(
        _has(change.commit, c) for c in commits(rebuilt, "HEAD")
    )


def _same_runs(published: pd.DataFrame | None, rebuilt: pd.DataFrame | None) -> list[str]:
    """The runs whose provenance row is the same on both sides: not re-made, so comparing them says nothing."""
    if published is None or rebuilt is None or "run" not in published.columns or "run" not in rebuilt.columns:
        return []
    columns = [c for c in published.columns if c in rebuilt.columns]
    mine = {r["run"]: tuple(r) for _, r in rebuilt[columns].astype(str).iterrows()}
    return [r["run"] for _, r in published[columns].astype(str).iterrows() if mine.get(r["run"]) == tuple(r)]


def _has(change: str, commit: str) -> bool:
    """Whether `commit` contains `change` (False for a commit this repository does not know)."""
    try:
        _git("merge-base", "--is-ancestor", change, commit)
    except ValueError:  # not an ancestor, or an unknown commit
        return False
    return True


def reproducibility(figure_id: str, profile: Profile, build: Path, revision: str = "HEAD") -> list[Path]:
    """Compare the build's curves of `figure_id` with the ones published at `revision`; write the comparison
    (md, csv) into the profile's figures folder, where `make publish` picks it up."""
    fig = registry.get_figure(figure_id)  # an unknown figure is named before any file is read
    figures = paths.figures_dir(build, profile.name)
    relative = fig.published(profile.name, "_curves.csv")
    found = published_table(relative, revision)
    if found is None:
        folder = f"figures/{profile.name}/"
        there = [p for p in _git("ls-tree", "--name-only", revision, folder).split() if p.endswith("_curves.csv")]
        raise ValueError(
            f"{relative} is not published at {revision}; the published curves of profile '{profile.name}' "
            f"there: {', '.join(there) or 'none'}"
        )
    published, changed_in = found
    rebuilt_file = figures / f"{figure_id}_curves.csv"
    if not rebuilt_file.exists():
        raise ValueError(f"{rebuilt_file} not found: build it first (make {figure_id} PROFILE={profile.name})")
    published_provenance = published_table(fig.published(profile.name, "_provenance.csv"), revision)
    provenance_file = figures / f"{figure_id}_provenance.csv"
    both = dict(
        published=published_provenance[0] if published_provenance else None,
        rebuilt=read_exactly(provenance_file) if provenance_file.exists() else None,
    )
    same_runs = _same_runs(*both.values())
    if same_runs and len(same_runs) == len(both["rebuilt"]):
        provenance_changed_in = published_provenance[1]
        raise ValueError(
            f"the curves published at {revision} are this build's own, from the same runs (their provenance "
            f"last changed in {provenance_changed_in}): compare with the revision before they were published, "
            f"e.g. AGAINST={provenance_changed_in.split()[0]}~1"
        )
    commits = {side: _counted(t, "commit") for side, t in both.items()}
    machines = {side: _counted(t, "machine") for side, t in both.items()}
    comparison = compare_curves(published, read_exactly(rebuilt_file))
    expected = {c.method: c for c in KNOWN_CHANGES if _changed_between(c, *both.values(), revision)}
    revision = _git("rev-parse", "--short", revision).strip()
    text = report(figure_id, profile, revision, changed_in, comparison, commits, machines, expected, same_runs)
    return [
        write_text(text, figures / f"{figure_id}_reproducibility.md"),
        write_table(comparison, figures / f"{figure_id}_reproducibility.csv"),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("figure", help="a figure with published curves, e.g. figure-4.2")
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build", type=Path)
    ap.add_argument("--against", default="HEAD", help="the git revision whose published curves to compare with")
    args = ap.parse_args(argv)
    try:
        written = reproducibility(args.figure, get_profile(args.profile), args.build, args.against)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(written[0].read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
