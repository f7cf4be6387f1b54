"""One page per profile: every figure and table with its caption, the thesis beside it, and each run's provenance.

The page opens with what a reader of the thesis asks first: the scale of this reproduction beside the thesis's,
and how each figure's verdict came out (its words counted). Then each figure, and last, closed until opened,
the provenance of every run."""

from __future__ import annotations

import base64
import datetime as dt
import html
import json
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from paperlib.experiment.profiles import Profile, scale
from paperlib.pipeline import paths
from paperlib.pipeline.fingerprint import REPOSITORY
from paperlib.pipeline.runs import build_folder
from paperlib.reporting import evaluation, registry

THESIS = "State Representation for Efficient Task Adaptation in Reinforcement Learning"
# The page's <title> as nbconvert writes it, from notebooks/report.ipynb's metadata (one for every profile);
# the page then names its profile in it (`title`), in the browser.
TITLE = f"Reproduction of '{THESIS}'"


def title(profile: Profile) -> str:
    return f"{TITLE} — {profile.name} profile"


def provenance(profile: Profile, build) -> pd.DataFrame:
    """One row per run of the profile: what made it and how it went (see registry.provenance_of)."""
    return registry.provenance_of(registry.all_runs(profile), build, profile)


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
    return fig.draw(registry.figure_inputs(fig.id, profile, build), folder)


@dataclass(frozen=True)
class Built:
    """The page's source: the figures and runs of a build folder, as `make` made them."""

    build: Path

    def files(self, fig, profile: Profile) -> list[Path]:
        return _files_to_show(fig, profile, self.build)

    def provenance(self, profile: Profile) -> pd.DataFrame:
        return provenance(profile, self.build)

    def of_figure(self, fig, prov: pd.DataFrame, profile: Profile) -> pd.DataFrame:
        return prov  # every run of the profile, once: the figure's are among them

    def compared(self, fig, profile: Profile) -> Path:
        return paths.figures_dir(self.build, profile.name) / f"{fig.id}_reproducibility.md"

    def currency(self, fig, profile: Profile) -> str | None:
        return None  # make's own business: `make publish` refuses a figure older than its runs

    def where(self, profile: Profile) -> str:
        return f"`{where(self.build, profile)}`"


def shown(profile: Profile, source) -> list[tuple]:
    """The page's figures with their files, in the registry's order; a part, drawn to be published before its
    whole, only while it is drawn and nothing it is a part of is (a task's row gives way to its domain's rows,
    and both to the whole table)."""
    source = source if isinstance(source, Built) else Built(build_folder(source))
    files_of = {fig.id: source.files(fig, profile) for fig in registry.FIGURES.values()}

    def wholes(fig):
        while fig.part_of:
            fig = registry.FIGURES[fig.part_of]
            yield fig

    return [
        (fig, files_of[fig.id])
        for fig in registry.FIGURES.values()
        if not fig.part_of or (files_of[fig.id] and not any(files_of[w.id] for w in wholes(fig)))
    ]


def machines(figure_id: str, prov: pd.DataFrame, profile: Profile) -> str | None:
    """Which machines made the figure's runs done, with their counts (None if it has none)."""
    names = {r.name for r in registry.all_runs(profile, [figure_id])}
    mine = prov[prov["run"].isin(names) & (prov["state"] == "done")]
    if mine.empty:
        return None
    counts = mine["machine"].fillna("").replace("", "not recorded").value_counts()
    line = f"*Its {len(mine)} runs done were made on:* " + "; ".join(f"{m} ({n})" for m, n in counts.items()) + "."
    if len(counts) > 1:
        line += (
            " Runs made on different machines can differ in the last digits of their results; they are compared "
            "as replicates."
        )
    return line


def published_drawing(fig, profile: Profile, root: Path = REPOSITORY) -> str | None:
    """For a figure not built here: where its last published drawing is (figures/<profile>/, committed) and
    how many seeds its runs had, since it may be from fewer seeds, or other code, than this checkout's; None
    where nothing of it is published."""
    files = [root / fig.published(profile.name, suffix) for suffix in fig.outputs]
    files = [f for f in files if f.exists()]
    if not files:
        return None
    seeds, prov = "", root / fig.published(profile.name, "_provenance.csv")
    if prov.exists():
        done = pd.read_csv(prov).query("state == 'done'")
        n = done["seed"].nunique()
        seeds = f", from {n} seed{'s' * (n != 1)} a run,"
    folder = files[0].parent.relative_to(root)
    return (
        f"its last published drawing{seeds} is in `{folder}/` (`{files[0].name}`, ...), to stand until it is drawn "
        f"again from this profile's runs"
    )


# --- the summary at the top: each figure's verdict, its words counted ------------------------------------------

# The words a verdict file (`<figure>_verdict.md`) gives each claim, one claim a bullet, in the order the summary
# counts them: against the thesis (plots.claim_word, evaluation.verdict_12_tasks), and figure-pretraining's
# against DDPG from scratch and across pretraining lengths.
VERDICT_WORDS = ("agrees", "opposite", "disagrees", "cannot tell", "ahead", "behind", "grows", "falls", "not run")
_SAID = "|".join(VERDICT_WORDS)
# a claim's word: the first in bold in its bullet, or one right after a colon (a claim without an s.e. to weigh)
_VERDICT_WORD = re.compile(rf"\*\*({_SAID})\*\*|: ({_SAID})\b")
_PLURAL = {"agrees": "agree", "disagrees": "disagree"}  # "3 agree"
# a verdict's comparison of two policies task by task, with no thesis number to weigh (plots.verdict_contrastive)
_COMPARISON = re.compile(r"^- (.+? against .+?: above on \d+, level on \d+, below on \d+ of \d+ tasks?)", re.M)


def verdict_words(text: str) -> Counter:
    """How many of a verdict's claims got each word: one bullet a claim, its word the first in bold (or, unbolded,
    the first right after a colon); bullets without one (a final return, an aggregate) are no claim."""
    found = (_VERDICT_WORD.search(line) for line in text.splitlines() if line.lstrip().startswith("- "))
    return Counter(m.group(1) or m.group(2) for m in found if m)


def counted(words: Counter) -> str:
    """'3 agree · 1 opposite · 8 cannot tell', in the order of VERDICT_WORDS."""
    return " · ".join(f"{words[w]} {_PLURAL.get(w, w)}" for w in VERDICT_WORDS if words[w])


def _verdict_file(files: list[Path]) -> Path | None:
    return next((f for f in files if f.name.endswith("_verdict.md")), None)


def summary(figures: list[tuple]) -> str:
    """What holds and what does not, as Markdown: one line a figure with a verdict, its words counted (linked to
    the figure below), and the figures not built."""
    verdicts = {fig.id: _verdict_file(files) for fig, files in figures}
    lines = []
    for fig, _ in figures:
        verdict = verdicts[fig.id]
        text = verdict.read_text() if verdict else ""
        words = verdict_words(text)
        if words:
            n = sum(words.values())
            lines.append(f"- [{fig.id}](#{fig.id}): {counted(words)} (of {n} claim{'s' * (n != 1)}) — {fig.title}")
        elif compared := _COMPARISON.findall(text):
            # a method the thesis proposes and never evaluates (figure-contrastive): its comparisons, counted
            lines.append(
                f"- [{fig.id}](#{fig.id}): no claim of the thesis to weigh — {fig.title}: " + "; ".join(compared)
            )
    missing = [fig for fig, files in figures if not files]
    page = [
        "## What holds and what does not",
        "",
        "Each figure's verdict, below it, weighs the thesis's claims one at a time against these runs. "
        "*agree*: these runs put the methods in the thesis's order, by more than 2 combined standard errors over "
        "seeds (Table A.1's claims: by a paired sign-flip test, p < 0.05); *opposite*: they put them the other "
        "way, as far; *cannot tell*: neither, with these seeds."
        + (
            " Figure-pretraining's words weigh a longer pretraining against a shorter one (*grows*, *falls*) and "
            "each against none (*ahead*, *behind*): URLB's question, not the thesis's."
            if verdicts.get("figure-pretraining")
            else ""
        ),
        "",
        *(lines or ["- No figure with a verdict is built for this profile yet."]),
    ]
    if missing:
        page += ["", "Not built for this profile yet: " + ", ".join(f"`{fig.id}`" for fig in missing) + "."]
    return "\n".join(page)


# --- the provenance of every run, closed until opened ----------------------------------------------------------

# What each column of registry.provenance_of says; the page describes only the columns its table has.
COLUMNS = {
    "run": "the run: a pretraining or a fine-tuning, with its task (or domain), method and seed",
    "state": "done, or not built",
    "seed": "its random seed",
    "frames": "the environment frames it trained for",
    "wall_min": "its training time, in minutes",
    "fps": "frames per second of training",
    "commit": "the git commit of the code that trained it (+dirty: with changes not committed)",
    "finished": "when it finished (or why that is not known)",
    "settings": "a digest of the settings and training code that shaped its result",
    "machine": "the processor it ran on (instruction set, threads, any GPU); 'A then B' for a run resumed on B",
    "made_with": "the digest `make` compares to tell whether the run is up to date: its settings and training "
    "code with its notebook and the environment lock; where this checkout's differs, `make` trains it again",
    "snapshots": "for a pretraining, a digest of its snapshot files, the weights fine-tuning starts from",
    "source": "committed (kept in the repository's results store) or built (only in this build folder)",
    "pretraining": "for a fine-tuning that loaded another making of its pretraining than the committed one (a copy: "
    "its weights, written by other code; a replicate: other weights from the same code and settings): that making's "
    "snapshots, commit and machine",
    "batched": "for a member of a batched run (`BATCH_SEEDS=1`): the seeds trained with it in one process, "
    "as a replicate of its single run (its own weights, data and generators; batched kernels may round otherwise)",
    "adopted": "for a run made by older code: the commit it was made at, the commit it was adopted at, and the "
    "check (`make adopt`) that the change between them leaves its results as they were",
}

# Every column in sight at 1400 px: the table fills the page's width and wraps its long cells (a run's name, its
# machine, an adoption), at their spaces where it can, rather than grow past the page; the short cells and the
# digests never. Scoped to the provenance, and specific enough to outweigh the notebook styles (which right-align
# the cells of an HTML output).
NO_WRAP = ("state", "seed", "frames", "wall_min", "fps", "source", "commit", "settings", "made_with", "snapshots")
NUMBERS = ("seed", "frames", "wall_min", "fps")
# fewer lines a row
MIN_WIDTH = {"run": "12em", "finished": "6.5em", "machine": "10em", "adopted": "12em", "pretraining": "12em"}
_P = ".jp-RenderedHTMLCommon .paperlib-provenance"
_STYLE = f"""<style>
details.paperlib-provenance > summary {{ cursor: pointer; font-size: 1.25em; margin: 1em 0 0.5em; }}
details.paperlib-provenance > summary strong {{ font-size: 1.1em; }}
{_P} table {{ table-layout: auto; width: 100%; font-size: 11px; margin: 0; }}
{_P} th, {_P} td {{ text-align: left; vertical-align: top; padding: 0.25em 0.35em; white-space: normal;
  overflow-wrap: anywhere; }}
{", ".join(f"{_P} .col-{c}" for c in NO_WRAP)} {{ white-space: nowrap; }}
{", ".join(f"{_P} td.col-{c}" for c in NUMBERS)} {{ text-align: right; }}
{" ".join(f"{_P} .col-{c} {{ min-width: {w}; }}" for c, w in MIN_WIDTH.items())}
.jp-RenderedHTMLCommon .paperlib-table th, .jp-RenderedHTMLCommon .paperlib-table td {{ text-align: left; }}
</style>"""


def _cell(value) -> str:
    return "" if not isinstance(value, str) and pd.isna(value) else html.escape(str(value))


def provenance_table(prov: pd.DataFrame) -> str:
    """The provenance as an HTML table, each cell of the class of its column (col-run, col-state, ...)."""
    columns = list(prov.columns)
    head = "".join(f'<th class="col-{html.escape(c)}">{html.escape(c)}</th>' for c in columns)
    rows = "".join(
        "<tr>" + "".join(f'<td class="col-{html.escape(c)}">{_cell(v)}</td>' for c, v in zip(columns, row)) + "</tr>"
        for row in prov.itertuples(index=False, name=None)
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"


def provenance_html(prov: pd.DataFrame) -> str:
    """The provenance table inside a closed <details>: its summary says how many runs are done, its text
    describes the columns the table has."""
    done = int((prov["state"] == "done").sum()) if "state" in prov else 0
    said = dict(COLUMNS)
    if "adopted" in prov:
        said["settings"] += " (for an adopted run, the digest it was adopted under)"
    described = "; ".join(f"<b>{html.escape(c)}</b>: {_inline_code(said[c])}" for c in prov.columns if c in said)
    shown = prov.round({"fps": 1}) if "fps" in prov else prov
    return (
        f'{_STYLE}<details class="paperlib-provenance"><summary><strong>Provenance of every run</strong>: '
        f"{done} of {len(prov)} runs done (open for what made each, where and when)</summary>"
        f"<p>One row a run. {described}.</p>"
        f"<p>Runs made on different machines can differ in the last digits of their results; the figures "
        f"compare them as replicates.</p>"
        f'<div class="paperlib-provenance">{provenance_table(shown)}</div></details>'
    )


def _inline_code(text: str) -> str:
    """Escaped, with `make`-style quotes as <code>."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


# --- the page ----------------------------------------------------------------------------------------------------


def _png(file: Path, alt: str) -> str:
    """The image embedded in the page, with its alt text (nbconvert's lab template drops an image output's)."""
    data = base64.b64encode(Path(file).read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(alt)}">'


def table_html(csv: Path) -> str:
    """A table figure's CSV as an HTML table, each cell its text as written (a pipe table's Markdown does not
    survive a cell with a '|' in it, as Table 3.1's q(z|s))."""
    t = pd.read_csv(csv, dtype=str, keep_default_na=False)
    return t.to_html(index=False, border=0, classes="paperlib-table")


def _caption(md: Path) -> str:
    """A table's Markdown without its table: the caption written above it."""
    return "\n".join(line for line in md.read_text().splitlines() if not line.lstrip().startswith("|")).strip()


def _title_script(profile: Profile) -> str:
    """Names the profile in the page's title (nbconvert's is the notebook's, one for every profile); only on
    that page, never in JupyterLab, whose window this output would be shown in."""
    old, new = (json.dumps(t).replace("</", "<\\/") for t in (TITLE, title(profile)))
    return f"<script>if (document.title === {old}) document.title = {new};</script>"


def show(profile: Profile, build) -> None:
    """Display the whole report in the notebook (nbconvert turns it into the page), from the figures of the
    build folder and the runs they were drawn from (committed or built)."""
    from IPython.display import HTML, Markdown, display

    source = Built(build_folder(build))
    prov = source.provenance(profile)
    figures = shown(profile, source)
    done = int((prov["state"] == "done").sum())
    display(
        Markdown(
            f"# Reproduction of “{THESIS}” — {profile.name} profile\n\n"
            f"The master's thesis (Seoul National University, 2023), its experiments made again: DIAYN "
            f"skills pretrained on URLB's domains, then fine-tuned by each method of its Table 3.1. The "
            f"`{profile.name}` profile ({profile.description}). Built {dt.datetime.now().strftime('%Y-%m-%d %H:%M')} "
            f"from {source.where(profile)}: {done} of {len(prov)} runs done.\n\n"
            f"**Scale:** {scale(profile)}."
        )
    )
    display(Markdown(summary(figures)))
    for fig, files in figures:
        display(HTML(f'<h2 id="{html.escape(fig.id)}">{html.escape(fig.id)}: {html.escape(fig.title)}</h2>'))
        if fig.thesis:
            display(Markdown(f"*The thesis:* {fig.thesis}."))
        if fig.id == "figure-4.2":  # Table A.1's values are at 100k fine-tuning frames: figure 4.2's length
            display(Markdown(_paper_walker_run()))
        if not files:
            published = published_drawing(fig, profile)
            display(
                Markdown(
                    f"*Not built for this profile* (`make {fig.id} PROFILE={profile.name}`)"
                    + (f"; {published}." if published else ".")
                )
            )
            continue
        for line in (source.currency(fig, profile), machines(fig.id, source.of_figure(fig, prov, profile), profile)):
            if line:
                display(Markdown(line))
        for f in files:
            if f.suffix == ".png":
                display(HTML(_png(f, f"{fig.id} at {profile.name}: {fig.title}")))
            elif f.suffix == ".md" and f.with_suffix(".csv") in files:  # a table: its caption, then the table
                display(Markdown(_caption(f)))
                display(HTML(table_html(f.with_suffix(".csv"))))
            elif f.suffix == ".md":
                display(Markdown(f.read_text()))
            elif f.name.endswith("_aggregates.csv") or f.name.endswith(f"_aggregates_{profile.name}.csv"):
                display(HTML(pd.read_csv(f).round(3).to_html(index=False)))  # figure 4.4's numbers, beside its bars
        compared = source.compared(fig, profile)
        if compared.exists():  # `make reproducibility`: these curves against the published ones
            text = compared.read_text()
            display(Markdown("###" + text[1:] if text.startswith("# ") else text))  # a heading under the figure's
    display(HTML(provenance_html(prov) + _title_script(profile)))
