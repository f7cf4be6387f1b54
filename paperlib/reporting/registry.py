"""The experiment registry: each figure or table as one record (its runs, its drawing, its files), and what derives from it."""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from paperlib.experiment.methods import METHODS
from paperlib.experiment.profiles import Profile, scale
from paperlib.pipeline import fingerprint, launch, paths, store
from paperlib.pipeline.outputs import write_json
from paperlib.pipeline.runs import ContrastiveRun, FinetuneRun, build_folder
from paperlib.reporting import plots
from paperlib.rl.envs import TASKS

# The code figures are drawn by (a change there redraws figures, never re-trains).
FIGURE_CODE = ("reporting.registry", "reporting.plots", "reporting.evaluation", "pipeline.outputs", "pipeline.store")

FIGURE_4_3_METHODS = ("same", "simple", "scratch_ctrl", "diayn_ctrl")
TWELVE_TASK_METHODS = ("same", "urlb_diayn", "ddpg")  # ddpg from scratch is the floor
PRETRAINING_LENGTH_METHODS = ("same", "urlb_diayn")
CONTRASTIVE_OBJECTIVES = ("nce", "fb")
CONTRASTIVE_DOMAIN = "walker"
DOMAINS = tuple(dict.fromkeys(TASKS.values()))  # the thesis's order: walker, quadruped, jaco


@dataclass(frozen=True)
class Figure:
    """One figure or table of the thesis: the runs it is drawn from and the function that draws it."""

    id: str
    title: str  # its caption's first line; also `make help`'s and the README's line for it
    runs: Callable[[Profile], list]
    draw: Callable[[plots.FigureInputs, Path], list]  # writes its files into the folder, returns them
    outputs: tuple[str, ...]  # the files it writes, as suffixes of its id
    thesis: str = ""  # what the thesis reports there, for the report page
    # the figure this is a part of (drawn and published before the whole can be; `make all` draws the whole only):
    # a task's row of Table A.1 is a part of its domain's rows, which are a part of the table
    part_of: str = ""
    thesis_finetune_frames: int = 0  # the thesis's fine-tuning length for it, where not Table A.2's 100k

    def fingerprint(self, profile: Profile) -> dict:
        """What shapes the drawing: the profile numbers it reads and the plotting code with all it imports (the
        training code too, through `runs`: a change there re-runs the runs anyway)."""
        settings = dict(figure=self.id, bootstrap_reps=profile.bootstrap_reps, seeds=list(profile.seeds))
        return fingerprint.with_inputs(dict(settings=settings, code=fingerprint.code(FIGURE_CODE)), "figures")

    def made_with_file(self, build, profile: Profile) -> Path:
        return paths.figures_dir(build, profile.name) / f"{self.id}.made_with.json"

    def target(self, build, profile: Profile) -> Path:
        """Its Make target: the executed figures notebook."""
        return paths.figures_dir(build, profile.name) / f"{self.id}.ipynb"

    def published(self, profile_name: str, suffix: str) -> str:
        """Where `make publish` puts one of its files, relative to the checkout: figures/<profile>/<id><suffix>,
        a part's in figures/<profile>/parts/."""
        return f"figures/{profile_name}/{'parts/' if self.part_of else ''}{self.id}{suffix}"

    def files(self, build, profile: Profile) -> list[Path]:
        folder = paths.figures_dir(build, profile.name)
        return [folder / f"{self.id}{suffix}" for suffix in self.outputs]


def _runs_4_2(p: Profile):
    return [FinetuneRun.of("walker_run", m, s, p) for m in METHODS for s in p.seeds]


def _runs_4_3(p: Profile):
    return [FinetuneRun.of("walker_run", m, s, p, p.long_finetune_frames) for m in FIGURE_4_3_METHODS for s in p.seeds]


def _runs_12_tasks(p: Profile):
    return [FinetuneRun.of(t, m, s, p) for t in TASKS for m in TWELVE_TASK_METHODS for s in p.seeds]


def _runs_one_task(task: str):
    """Table A.1's runs on one task: a part that can be drawn, and published, once that task's runs are done,
    before the others' (the 12-task run spans sessions, each on a fresh machine, and one domain's runs outlast a
    session; a part fits one: its two pretrainings and six fine-tunings)."""
    return lambda p: [r for r in _runs_12_tasks(p) if r.task == task]


def _runs_one_domain(domain: str):
    """Table A.1's runs on one domain's 4 tasks: a part whose verdict judges the thesis's claims on that domain
    (its sign test and aggregates), drawn once the domain's runs are done."""
    return lambda p: [r for r in _runs_12_tasks(p) if TASKS[r.task] == domain]


def _runs_pretraining(p: Profile):
    """URLB's question: fine-tuned return against pretraining length (every snapshot; DDPG stands at 0)."""
    return [FinetuneRun.of("walker_run", "ddpg", s, p) for s in p.seeds] + [
        FinetuneRun.of("walker_run", m, s, p, snapshot_frame=f)
        for m in PRETRAINING_LENGTH_METHODS
        for f in p.snapshot_frames
        for s in p.seeds
    ]


def _runs_contrastive(p: Profile):
    tasks = [t for t, d in TASKS.items() if d == CONTRASTIVE_DOMAIN]
    return [ContrastiveRun(CONTRASTIVE_DOMAIN, o, s) for o in CONTRASTIVE_OBJECTIVES for s in p.seeds] + [
        FinetuneRun.of(t, "same", s, p) for t in tasks for s in p.seeds
    ]


_CURVES = (".png", ".pdf", "_curves.csv", "_final.csv", "_verdict.md", "_provenance.csv")
_TABLE = (".md", ".tex", ".csv")
_TABLE_A1 = (*_TABLE, "_full.csv", "_normalised.csv", "_verdict.md", "_provenance.csv")  # the whole and its parts
FIGURES: dict[str, Figure] = {
    f.id: f
    for f in [
        Figure(
            "figure-4.2",
            "Fine-tuning on walker_run, all 7 methods (thesis Fig. 4.2)",
            _runs_4_2,
            plots.figure_4_2,
            _CURVES,
            "100k frames after 2M pretraining: same ≈ simple > controllers ≈ orig_diayn > ddpg > urlb_diayn",
        ),
        Figure(
            "figure-4.3",
            "Fine-tuning on walker_run for the profile's long length, state-agnostic vs state-aware mixes (thesis Fig. 4.3: 2M frames)",
            _runs_4_3,
            plots.figure_4_3,
            _CURVES,
            "2M frames: the controllers end above same and simple; diayn_ctrl above scratch_ctrl",
            thesis_finetune_frames=plots.THESIS_FIGURE_4_3_FRAMES,
        ),
        Figure(
            "figure-4.4",
            "Expert-normalised return on the 12 URLB tasks (thesis Fig. 4.4)",
            _runs_12_tasks,
            plots.figure_4_4,
            (".png", ".pdf", "_normalised.csv", "_aggregates.csv", "_provenance.csv"),
            "same above URLB's DIAYN on all 12 tasks",
        ),
        Figure(
            "table-A.1",
            "Return after fine-tuning on the 12 tasks, beside the paper's (thesis Table A.1)",
            _runs_12_tasks,
            plots.table_a1,
            _TABLE_A1,
            "same beats URLB's DIAYN on 12 of 12 tasks, URLB's best other method on 9",
        ),
        *(
            Figure(
                f"table-A.1-{d}",
                f"Table A.1's {d} rows alone: drawn once its 4 tasks' runs are done, a part of the table",
                _runs_one_domain(d),
                plots.table_a1,
                _TABLE_A1,
                f"same's mean above URLB DIAYN's on {d}'s 4 tasks, and its expert-normalised mean",
                part_of="table-A.1",
            )
            for d in DOMAINS
        ),
        *(
            Figure(
                f"table-A.1-{t}",
                f"Table A.1's {t} row alone: drawn once its runs are done, a part of the {d} rows",
                _runs_one_task(t),
                plots.table_a1,
                _TABLE_A1,
                f"same's mean above URLB DIAYN's on {t}",
                part_of=f"table-A.1-{d}",
            )
            for t, d in TASKS.items()
        ),
        Figure(
            "figure-pretraining",
            "Fine-tuning on walker_run against pretraining length (URLB's own question)",
            _runs_pretraining,
            plots.figure_pretraining,
            (".png", ".pdf", "_final.csv", "_verdict.md", "_provenance.csv"),
            "not in the thesis (its runs all start from 2M frames of pretraining); URLB's paper asks it",
        ),
        Figure(
            "table-3.1",
            "The fine-tuning methods (thesis Table 3.1), from the method registry",
            lambda p: [],
            plots.table_3_1_files,
            _TABLE,
        ),
        Figure(
            "figure-contrastive",
            "Zero-shot adaptation of the contrastive representation (thesis Sec. 3.2)",
            _runs_contrastive,
            plots.figure_contrastive,
            (".png", ".pdf", "_returns.csv", "_summary.csv", "_verdict.md", "_provenance.csv"),
            "not evaluated in the thesis",
        ),
    ]
}


def get_figure(figure_id: str) -> Figure:
    try:
        return FIGURES[figure_id]
    except KeyError:
        raise ValueError(f"unknown figure {figure_id!r}; valid figures: {', '.join(FIGURES)}") from None


def get_figure_runs(figure_id: str, profile: Profile) -> list:
    return get_figure(figure_id).runs(profile)


def all_runs(profile: Profile, figure_ids=None) -> list:
    """Every run of every figure (or of those named), each once, the runs they need included, in a stable
    order."""
    figures = list(FIGURES.values()) if figure_ids is None else [get_figure(f) for f in figure_ids]
    seen, order = set(), []

    def visit(run):
        for need in run.needs():
            visit(need)
        if run not in seen:
            seen.add(run)
            order.append(run)

    for f in figures:
        for r in f.runs(profile):
            visit(r)
    return order


def with_needs(runs) -> list:
    """The runs and the pretrainings they load, each once, pretrainings first: a figure's provenance rows."""
    return list(dict.fromkeys([n for r in runs for n in r.needs()] + runs))


def describe(profile: Profile, runs, thesis_finetune_frames: int = 0) -> str:
    """The figure's scale beside the thesis's: its fine-tuning budgets and seed count, the profile's networks."""
    budgets = sorted({r.budget for r in runs if isinstance(r, FinetuneRun)})
    return scale(profile, budgets or None, len({r.seed for r in runs}) or None, thesis_finetune_frames)


def machine_name(m: dict) -> str:
    """'AMD EPYC, AVX2, 1 thread' (and its GPU): what of a run's machine its arithmetic depends on."""
    threads = m.get("threads")
    parts = [m.get("cpu") or "?", m.get("cpu_capability") or "?", f"{threads} thread{'s' * (threads != 1)}"]
    return ", ".join(parts + ([m["gpu"]] if m.get("gpu") else []))


def provenance_of(runs, build, profile: Profile) -> pd.DataFrame:
    """One row per run: what made it (commit, settings digest, the digest of its record, an adoption over a
    verified code change, the machine, a pretraining's snapshots) and how it went (seed, frames, wall time, fps,
    when it finished), from its committed record where that is current, else from the build folder."""
    rows = []
    for r in runs:
        record, source = store.current_record(r, profile), "committed"
        if record is None and store.finished_in(r, build, profile):
            record, source = store.record_from_build(r, build, profile), "built"
        if record is None:
            rows.append(dict(run=r.name, state="not built", seed=r.seed, frames=r.frames(profile)))
            continue
        digest = record["made_with"].get("digest")
        row = dict(
            run=r.name,
            state="done",
            seed=r.seed,
            frames=r.frames(profile),
            wall_min=round((record.get("wall_s") or 0) / 60, 1),
            fps=record.get("fps"),
            commit=(record.get("commit") or "?")[:10] + ("+dirty" if record.get("dirty") else ""),
            finished=_finished(record),
            settings=record.get("settings_digest") or digest,
            machine=" then ".join(map(machine_name, record.get("machines", []))) or "not recorded",
            made_with=digest or "not recorded",
            snapshots=record.get("snapshots", ""),
            source=source,
        )
        other = store.loaded_making(r, record, profile) if source == "committed" else None
        if other:  # a figure may mix fine-tunings of two makings of a pretraining: it says which loaded which
            made = " then ".join(map(machine_name, other.get("machines") or [])) or "a machine not recorded"
            what = "a copy (the same weights, written by other code)" if other["kind"] == "copy" else "a replicate"
            row["pretraining"] = (
                f"loaded {what} of its pretraining, snapshots {other['snapshots']} "
                f"(made at {(other.get('commit') or '?')[:10]} on {made})"
            )
        if record.get("batched"):  # a figure may mix batched members and single runs: it says which is which
            row["batched"] = "seeds " + ",".join(map(str, record["batched"]["seeds"])) + " in one process"
        last = (record.get("adopted") or [None])[-1]
        if last and last.get("new_digest") == digest:
            row.update(
                settings=last["new_digest"],
                adopted=f"made at {last['from'][:10]}, adopted at {last['to'][:10]} ({last['check']['summary']})",
            )
        rows.append(row)
    return pd.DataFrame(rows)


def _finished(record: dict) -> str:
    """When the run finished, to the minute, or what is known instead."""
    if not record.get("finished"):
        return record.get("finished_note") or "not recorded"
    return dt.datetime.fromisoformat(record["finished"]).strftime("%Y-%m-%d %H:%M")


def _refuse_unfinished(tuned, curves: pd.DataFrame, build, profile: Profile) -> None:
    """A figure's final returns are at each run's last frame: a run still going (its eval table written up to
    where it is) would pass for finished. Name every such run and the frame it is at."""
    if curves.empty:
        return
    last = curves.groupby(["task", "method", "seed", "snapshot_frame"])["frame"].max()
    short = [
        f"{r.name} at frame {int(last.get((r.task, r.method, r.seed, r.snapshot_frame), 0)):,}"
        for r in tuned
        if last.get((r.task, r.method, r.seed, r.snapshot_frame), 0) < r.budget
    ]
    if short:
        raise ValueError(
            f"unfinished runs: {'; '.join(short)}; their eval tables stop short of their frames. "
            f"Finish them first (make status PROFILE={profile.name} shows where each is)"
        )


def figure_inputs(figure_id: str, profile: Profile, build: str | Path = "build") -> plots.FigureInputs:
    """The figure's record and its runs' results (a missing result is an error naming its file)."""
    fig = get_figure(figure_id)
    runs = fig.runs(profile)
    tuned = [r for r in runs if isinstance(r, FinetuneRun)]
    zero = [r for r in runs if isinstance(r, ContrastiveRun)]
    curves = store.read_results([store.result_table(r, build, profile) for r in tuned]) if tuned else pd.DataFrame()
    _refuse_unfinished(tuned, curves, build, profile)
    return plots.FigureInputs(
        figure_id=fig.id,
        title=fig.title,
        profile=profile,
        description=describe(profile, runs, fig.thesis_finetune_frames),
        curves=curves,
        zero_shot=store.read_results([store.result_table(r, build, profile) for r in zero]) if zero else pd.DataFrame(),
        methods=list(dict.fromkeys(r.method for r in tuned)),  # in the order the record lists its runs
        provenance=provenance_of(with_needs(runs), build, profile),
    )


def make_figure(figure_id: str, profile: Profile, build: str | Path = "build") -> list[Path]:
    """Draw `figure_id` for `profile` from its runs' results; returns the files written."""
    build = build_folder(build)
    data, fig = figure_inputs(figure_id, profile, build), get_figure(figure_id)
    tgt = fig.target(build, data.profile)
    with launch.writing(tgt, figure_id) as under_make:
        if not under_make:  # drawn here, not by make's notebook: make draws it again (its target made last)
            tgt.unlink(missing_ok=True)
        made = fig.made_with_file(build, data.profile)
        made.unlink(missing_ok=True)
        fp = fig.fingerprint(data.profile)
        written = fig.draw(data, paths.figures_dir(build, data.profile.name))
        wrote, named = sorted({Path(w).name for w in written}), sorted({f.name for f in fig.files(build, data.profile)})
        if wrote != named:  # `make publish` copies a figure's files by these names, and only these
            raise RuntimeError(f"{figure_id} wrote {wrote}, but its record names {named} as its outputs")
        write_json(fp, made)
        return written
