"""One page per profile: every figure and table with its caption, the thesis beside it, and each run's provenance."""

from __future__ import annotations

import base64
import datetime as dt
import html
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from . import assembly, evaluation, experiments, paths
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


def _current(run: str, state: str, made_with: str, digest: str | None) -> str:
    """A published making of a run: current here (`yes`: this checkout's make would take it as it is), `no`,
    or `not recorded` (published by code that kept no digest)."""
    if state != "done":
        return ""
    return "yes" if made_with == digest else "not recorded" if made_with in NA else "no"


@dataclass(frozen=True)
class Published:
    """The page's source: the figures `make publish` (or `make assemble`) put in a folder, for a profile whose
    runs no one build folder holds any longer (a long run across sessions, each on a machine of its own).
    Each run is checked against this checkout's code and settings, so that a figure of older code is marked."""

    folder: Path
    build: Path  # only to draw a figure that needs no runs (table 3.1)
    # each run's fingerprint digest here, asked once for the page (hashing the code it names takes a while)
    digests: dict = field(default_factory=dict, compare=False, repr=False)
    # each figure's published provenance, read once for the page (provenance, currency and of_figure ask it)
    tables: dict = field(default_factory=dict, compare=False, repr=False)

    def _digest(self, run, profile: Profile) -> str:
        if run.name not in self.digests:
            self.digests[run.name] = run.fingerprint(profile)["digest"]
        return self.digests[run.name]

    def _published(self, fig, suffix: str, profile: Profile) -> Path:
        return assembly.published(fig.id, suffix, profile, self.folder)

    def files(self, fig, profile: Profile) -> list[Path]:
        files = [f for s in fig.outputs if (f := self._published(fig, s, profile)).exists()]
        return files or _drawn_now(fig, profile, self.build)

    def _figure_provenance(self, fig, profile: Profile) -> pd.DataFrame | None:
        if fig.id not in self.tables:
            f = self._published(fig, "_provenance.csv", profile)
            table = pd.read_csv(f, dtype=str, keep_default_na=False) if f.exists() else None  # digests as text
            kept = {c: "not recorded" for c in ("made_with", "machine") if table is not None and c not in table}
            self.tables[fig.id] = None if table is None else table.assign(**kept)  # kept: published by older code
        return self.tables[fig.id]

    def provenance(self, profile: Profile) -> pd.DataFrame:
        """One row per making of each of the profile's runs (a pretraining made again for another part: a row
        each time), `published in` naming its figures; a run in none is `not published`. `current`: whether
        its made_with is its fingerprint here, the digest make compares."""
        tables = []
        for fig in experiments.FIGURES.values():
            t = self._figure_provenance(fig, profile)
            if t is not None:
                tables.append(t.assign(**{"published in": fig.id}))
        runs = experiments.all_runs(profile)
        made = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["run", "made_with"])
        making = [c for c in assembly.MAKING if c in made]
        merged = made.groupby(making, sort=False, dropna=False).agg(
            {c: "first" for c in made if c not in making and c != "published in"} | {"published in": ", ".join}
        )
        merged = merged.reset_index()[list(made.columns)]  # the columns in the order published
        order = {r.name: i for i, r in enumerate(runs)}
        unpublished = [r for r in runs if r.name not in set(merged["run"])]
        missing = pd.DataFrame(
            dict(
                run=[r.name for r in unpublished],
                state="not published",
                seed=[str(r.seed) for r in unpublished],
                frames=[str(r.frames(profile)) for r in unpublished],
            )
        )
        rows = pd.concat([merged, missing], ignore_index=True)  # a run published that is none of this checkout's: "no"
        digest = {r.name: self._digest(r, profile) for r in runs}
        rows["current"] = [
            _current(*row, digest.get(row[0])) for row in zip(rows["run"], rows["state"], rows["made_with"])
        ]
        rows = rows.iloc[sorted(range(len(rows)), key=lambda i: order.get(rows["run"].iloc[i], len(order)))]
        return rows.reset_index(drop=True).fillna("")

    def of_figure(self, fig, prov: pd.DataFrame, profile: Profile) -> pd.DataFrame:
        mine = self._figure_provenance(fig, profile)
        return prov.iloc[:0] if mine is None else mine  # its own makings, not another figure's

    def compared(self, fig, profile: Profile) -> Path:
        return self._published(fig, "_reproducibility.md", profile)

    def currency(self, fig, profile: Profile) -> str | None:
        """Whether every run of the published figure is current here, or which are not."""
        mine = self._figure_provenance(fig, profile)
        if mine is None:
            return (
                "*Not checked: its published files have no provenance of its runs, so whether they are current "
                "here cannot be told.*"
                if fig.runs(profile)
                else None
            )
        every = experiments.with_needs(fig.runs(profile))
        digests = {r.name: self._digest(r, profile) for r in every}
        stale = assembly.not_current(mine.drop_duplicates("run").set_index("run"), digests)
        if not stale:
            return f"*Current here: all its {len(every)} runs were made with this checkout's code and settings.*"
        return (
            f"*Not current here: {len(stale)} of its {len(every)} runs were made with other code or settings than "
            f"this checkout's, or its provenance does not say they were ({assembly.some(stale)}); `make {fig.id} "
            f"publish PROFILE={profile.name}` makes it again.*"
        )

    def where(self, profile: Profile) -> str:
        return f"the figures published in `{self.folder}`, each with the provenance of its runs"


def source_of(profile: Profile, build, published="") -> Built | Published:
    """The page's source: the build folder, or the folder of the figures published (`make report
    PUBLISHED=figures`), refused if it holds none of the profile's."""
    build = build_folder(build)
    if not published:
        return Built(build)
    folder = Path(published)
    if not any(folder.glob(f"*_{profile.name}.*")):
        raise ValueError(
            f"no figure published at {profile.name} in {folder}: make publish PROFILE={profile.name} first, or "
            f"make report PROFILE={profile.name} without PUBLISHED, from the build"
        )
    return Published(folder, build)


def shown(profile: Profile, source) -> list[tuple]:
    """The page's figures with their files, in the registry's order; a part, drawn to be published before its
    whole, only while it is there and the whole is not."""
    source = source if isinstance(source, (Built, Published)) else Built(build_folder(source))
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


def show(profile: Profile, build, published: str = "") -> None:
    """Display the whole report in the notebook (nbconvert turns it into the page): from the build folder, or
    from the figures published in the folder `published`."""
    from IPython.display import HTML, Markdown, display

    source = source_of(profile, build, published)
    prov = source.provenance(profile)
    done = prov[prov["state"] == "done"]
    counted = (
        f"{len(done)} of {len(prov)} runs done"
        if isinstance(source, Built)
        else f"{done['run'].nunique()} of {prov['run'].nunique()} runs published, "
        f"{(done['current'] == 'yes').sum()} of those makings current here"
    )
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
            how = "built" if isinstance(source, Built) else "published"
            display(Markdown(f"*Not {how} for this profile* (`make {fig.id} PROFILE={profile.name}`)."))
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
            "verified not to alter results."
            + (
                ""
                if isinstance(source, Built)
                else " From published figures: a run made more than once (a pretraining remade for another part) "
                "has a row for each making; `published in` names the figures of each, `current` says whether "
                "this checkout's make would take it as it is."
            )
        )
    )
    display(HTML(prov.to_html(index=False, na_rep="")))
