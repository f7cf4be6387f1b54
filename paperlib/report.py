"""One page per profile: every figure and table with its caption, the thesis beside it, and each run's provenance."""

from __future__ import annotations

import datetime as dt
import tempfile
from pathlib import Path

import pandas as pd

from . import evaluation, experiments, paths
from .config import Profile
from .fingerprint import REPOSITORY
from .runs import build_folder


def provenance(profile: Profile, build) -> pd.DataFrame:
    """One row per run of the profile: what made it and how it went (see experiments.provenance_of)."""
    return experiments.provenance_of(experiments.all_runs(profile), build, profile)


def _paper_walker_run() -> str:
    t = evaluation.paper_table().set_index("task").loc["walker_run"]
    return (
        f"The thesis, Table A.1, walker_run after 100k fine-tuning frames (2M pretraining, 3 seeds): "
        f"same {t.same_mean} ± {t.same_se}, URLB's DIAYN {t.urlb_diayn_mean} ± {t.urlb_diayn_se}, URLB's best "
        f"other method {t.other_best_mean} ± {t.other_best_se}; the expert scores {t.expert}."
    )


def where(build, profile: Profile) -> str:
    """The profile's build folder as a reader of the page can use it: relative to the repository (no path
    of the machine that made it)."""
    folder = (Path(build) / profile.name).resolve()
    try:
        return str(folder.relative_to(REPOSITORY))
    except ValueError:
        return f"{folder.parent.name}/{folder.name} (a build folder outside the repository)"


def _files_to_show(fig, profile: Profile, build) -> list[Path]:
    """The figure's files; one that needs no runs (table 3.1) is drawn now if it was not built."""
    files = [f for f in fig.files(build, profile) if f.exists()]
    if not files and not fig.runs(profile):
        folder = Path(tempfile.mkdtemp(prefix=f"report-{fig.id}-"))
        files = fig.draw(experiments.figure_inputs(fig.id, profile, build), folder)
    return files


def shown(profile: Profile, build) -> list[tuple]:
    """The page's figures with their files, in the registry's order; a part, drawn to be published before its
    whole, only while it is built and the whole is not."""
    files_of = {fig.id: _files_to_show(fig, profile, build) for fig in experiments.FIGURES.values()}
    return [
        (fig, files_of[fig.id])
        for fig in experiments.FIGURES.values()
        if not fig.part_of or (files_of[fig.id] and not files_of[fig.part_of])
    ]


def machines(figure_id: str, prov: pd.DataFrame, profile: Profile) -> str | None:
    """Which machines made the figure's runs done, with their counts (None if it has none): runs of two
    machines are replicates, not copies (a run's numbers depend on its machine's arithmetic)."""
    names = {r.name for r in experiments.all_runs(profile, [figure_id])}
    mine = prov[prov["run"].isin(names) & (prov["state"] == "done")]
    if mine.empty:
        return None
    counts = mine["machine"].fillna("").replace("", "not recorded").value_counts()
    line = f"*Its {len(mine)} runs done were made on:* " + "; ".join(f"{m} ({n})" for m, n in counts.items()) + "."
    if len(counts) > 1:
        line += (
            " Runs of different machines are replicates, not copies: their numbers part from the first "
            "evaluation on (`benchmarks/arithmetic.py`)."
        )
    return line


def show(profile: Profile, build) -> None:
    """Display the whole report in the notebook (nbconvert turns it into the page)."""
    from IPython.display import HTML, Image, Markdown, display

    build = build_folder(build)
    prov = provenance(profile, build)
    done = prov[prov["state"] == "done"]
    display(
        Markdown(
            f"# Results of the `{profile.name}` profile\n\n{profile.description}. Built "
            f"{dt.datetime.now().strftime('%Y-%m-%d %H:%M')} from `{where(build, profile)}`: {len(done)} of "
            f"{len(prov)} runs done. "
            f"Pretraining {profile.pretrain_frames:,} frames, fine-tuning {profile.finetune_frames:,} frames, seeds "
            f"{list(profile.seeds)}, networks of width {profile.agent.hidden_dim}."
        )
    )
    for fig, files in shown(profile, build):
        display(Markdown(f"## {fig.id}: {fig.title}" + (f"\n\n*The thesis:* {fig.thesis}." if fig.thesis else "")))
        if fig.id == "figure-4.2":  # Table A.1's values are at 100k fine-tuning frames: figure 4.2's length
            display(Markdown(_paper_walker_run()))
        if not files:
            display(Markdown(f"*Not built for this profile* (`make {fig.id} PROFILE={profile.name}`)."))
        made_on = machines(fig.id, prov, profile) if files else None
        if made_on:
            display(Markdown(made_on))
        for f in files:
            if f.suffix == ".png":
                display(Image(filename=str(f)))
            elif f.suffix == ".md":
                display(Markdown(f.read_text()))
            elif f.name.endswith("_aggregates.csv"):  # figure 4.4's numbers, beside its bars
                display(HTML(pd.read_csv(f).round(3).to_html(index=False)))
        compared = paths.figures_dir(build, profile.name) / f"{fig.id}_reproducibility.md"
        if files and compared.exists():  # `make reproducibility`: these curves against the published ones
            text = compared.read_text()
            display(Markdown("###" + text[1:] if text.startswith("# ") else text))  # a heading under the figure's
    display(
        Markdown(
            "## Provenance of every run\n\ncommit: the code that trained it; settings: the digest of the "
            "settings and training code that shaped its result, as its run.json records it (for a run adopted, the "
            "digest it was adopted under); made_with: the digest `make` compares, of the same with the run's "
            "notebook and the environment lock (one that differs from the run's fingerprint here means `make` "
            "re-runs it); adopted: the commit whose code made it, when `make adopt` carried it over a change "
            "verified not to alter results."
        )
    )
    display(HTML(prov.to_html(index=False, na_rep="")))
