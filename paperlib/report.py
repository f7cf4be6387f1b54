"""One page per profile: every figure and table with its caption, the thesis beside it, and each run's provenance."""

from __future__ import annotations

import base64
import datetime as dt
import html
from dataclasses import dataclass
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
    return files or _drawn_now(fig, profile, build)


def _drawn_now(fig, profile: Profile, build) -> list[Path]:
    """A figure that needs no runs (table 3.1), drawn beside the page (the page's own build product, so it
    is neither taken for the figure's `make` nor left in the temporary folder); nothing for one with runs."""
    if fig.runs(profile):
        return []
    folder = Path(build) / profile.name / "report" / fig.id
    folder.mkdir(parents=True, exist_ok=True)
    return fig.draw(experiments.figure_inputs(fig.id, profile, build), folder)


NA = ("", "not recorded")  # a made_with that says nothing: no record, or published by code that kept none


@dataclass(frozen=True)
class Built:
    """The page's source: the figures and runs of a build folder, as `make` made them."""

    build: Path

    def files(self, fig, profile: Profile) -> list[Path]:
        return _files_to_show(fig, profile, self.build)

    def provenance(self, profile: Profile) -> pd.DataFrame:
        return provenance(profile, self.build)

    def of_figure(self, fig, prov: pd.DataFrame, profile: Profile) -> pd.DataFrame:
        return prov  # one making of each run here: the figure's are among them

    def compared(self, fig, profile: Profile) -> Path:
        return paths.figures_dir(self.build, profile.name) / f"{fig.id}_reproducibility.md"

    def currency(self, fig, profile: Profile) -> str | None:
        return None  # make's own business: `make publish` refuses a figure not current

    def where(self, profile: Profile) -> str:
        return f"`{where(self.build, profile)}`"


def shown(profile: Profile, source) -> list[tuple]:
    """The page's figures with their files, in the registry's order; a part, drawn to be published before its
    whole, only while it is there and the whole is not."""
    source = source if isinstance(source, Built) else Built(build_folder(source))
    files_of = {fig.id: source.files(fig, profile) for fig in experiments.FIGURES.values()}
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


def _png(file: Path, alt: str) -> str:
    """The image embedded in the page, with its alt text (nbconvert's lab template drops an image output's)."""
    data = base64.b64encode(Path(file).read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(alt)}">'


def show(profile: Profile, build) -> None:
    """Display the whole report in the notebook (nbconvert turns it into the page), from the figures of the
    build folder and the runs they were drawn from (committed or built)."""
    from IPython.display import HTML, Markdown, display

    source = Built(build_folder(build))
    prov = source.provenance(profile)
    done = prov[prov["state"] == "done"]
    counted = f"{len(done)} of {len(prov)} runs done"
    display(
        Markdown(
            f"# Results of the `{profile.name}` profile\n\n{profile.description}. Built "
            f"{dt.datetime.now().strftime('%Y-%m-%d %H:%M')} from {source.where(profile)}: {counted}. "
            f"Pretraining {profile.pretrain_frames:,} frames, fine-tuning {profile.finetune_frames:,} frames, seeds "
            f"{list(profile.seeds)}, networks of width {profile.agent.hidden_dim}."
        )
    )
    for fig, files in shown(profile, source):
        display(Markdown(f"## {fig.id}: {fig.title}" + (f"\n\n*The thesis:* {fig.thesis}." if fig.thesis else "")))
        if fig.id == "figure-4.2":  # Table A.1's values are at 100k fine-tuning frames: figure 4.2's length
            display(Markdown(_paper_walker_run()))
        if not files:
            display(Markdown(f"*Not built for this profile* (`make {fig.id} PROFILE={profile.name}`)."))
            continue
        for line in (source.currency(fig, profile), machines(fig.id, source.of_figure(fig, prov, profile), profile)):
            if line:
                display(Markdown(line))
        for f in files:
            if f.suffix == ".png":
                display(HTML(_png(f, f"{fig.id} at {profile.name}: {fig.title}")))
            elif f.suffix == ".md":
                display(Markdown(f.read_text()))
            elif f.name.endswith("_aggregates.csv") or f.name.endswith(f"_aggregates_{profile.name}.csv"):
                display(HTML(pd.read_csv(f).round(3).to_html(index=False)))  # figure 4.4's numbers, beside its bars
        compared = source.compared(fig, profile)
        if compared.exists():  # `make reproducibility`: these curves against the published ones
            text = compared.read_text()
            display(Markdown("###" + text[1:] if text.startswith("# ") else text))  # a heading under the figure's
    display(
        Markdown(
            "## Provenance of every run\n\ncommit: the code that trained it; settings: the digest of the "
            "settings and training code that shaped its result, as its run.json records it (for a run adopted, the "
            "digest it was adopted under); made_with: the digest `make` compares, of the same with the run's "
            "notebook and the environment lock (one that differs from the run's fingerprint here means `make` "
            "re-runs it); adopted: the commit whose code made it, when `make adopt` carried it over a change "
            "verified not to alter results; source: committed (in the results store) or built (in the build folder)."
        )
    )
    display(HTML(prov.to_html(index=False, na_rep="")))
