"""The DAG as Makefile rules, derived from the experiment registry (`python -m paperlib.commands.dag`), with each
target's fingerprint file: a run re-runs when the settings or code that shape its result change, and only then."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from paperlib.experiment.profiles import PROFILES, Profile, get_profile
from paperlib.pipeline import paths, store
from paperlib.pipeline.outputs import write_text
from paperlib.pipeline.runs import BATCHABLE, BatchedRun, PretrainRun, fingerprints, made, target
from paperlib.reporting import registry

# `make help`: the variables (the targets come from the registry)
VARIABLES = {
    "PROFILE": f"which profile: {' | '.join(PROFILES)} (default small)",
    "BUILD": "output folder (default build); runs and figures are made in BUILD/PROFILE/",
    "RESULTS": "the results store (default results): finished runs as committed data, RESULTS/PROFILE/",
    "RUN_THREADS": "torch threads per run (default 1: runs go in parallel, one per core)",
    "BATCH_SEEDS": "1: the seeds still to make of each pretraining and fine-tuning as one batched run (default: one run each)",
    "LAUNCH": "prefix for each run: empty runs here, LAUNCH=slurm submits each run with srun",
    "SRUN_EXTRA": "extra srun options with LAUNCH=slurm (partition, account, ...)",
    "FROM": "make adopt: the commit whose code made the runs being carried over; make keep: the build folder",
    "FIGURES": "make status: only the runs of these figures (default: every figure's)",
    "FIGURE": "make reproducibility: the figure whose curves to compare (default figure-4.2)",
    "AGAINST": "make reproducibility: the git revision of the published curves (default HEAD)",
    "SOAK_KERNELS": "make soak-kernels: notebooks at once (default 16); SOAK_ROUNDS: rounds (default 10)",
    "SLURM_GOALS": "make test-slurm: the DAG goals to run through the cluster (default all, at tiny)",
    "PYTHON, VENV": "the Python that builds the environment (python3) and where it goes (.venv)",
}
TOOLS = {
    "all": "every figure and table of the profile (the parts aside: their wholes)",
    "status": "runs: done / running / interrupted / stale (and why) / missing, time left, finals so far, runs done per figure",
    "adopt": "FROM=<commit>: carry finished runs (built or committed) over a code change checked not to alter results",
    "keep": "put the finished runs of BUILD (or FROM=<build folder>) into the results store, to commit",
    "report": "one HTML page with every figure and table of the profile and its provenance",
    "reproducibility": "FIGURE's re-made eval curves against the published ones: identical, or where they part",
    "publish": "copy the profile's figures, tables and report into figures/PROFILE/ (parts in parts/); current ones only",
    "test": "unit tests + the tiny DAG end to end (CI runs it, with lint, the browser test and test-slurm)",
    "unit": "the unit tests alone (no DAG, no browser)",
    "lint": "ruff: the linter and the formatter's check; CITATION.cff validated by cffconvert",
    "test-browser": "JupyterLab in headless Chromium: the notebooks run and show their plots",
    "lab": "JupyterLab with the kernel 'Python (paperlib)'",
    "bench": "update and loop throughput (benchmarks/)",
    "bench-learning": "the optimised paths learn what the plain one does",
    "bench-batched": "N seeds in one process against N single runs: update and loop speed per member",
    "test-slurm": "the tiny DAG through a throw-away one-node Slurm cluster",
    "soak-kernels": "SOAK_KERNELS notebooks at once (16), SOAK_ROUNDS times (10): kernels never collide",
    "venv": "build .venv from environment.lock (goals that run code do it first when it or pyproject.toml changed)",
    "lock": "regenerate environment.lock from requirements.in",
    "clean": "delete BUILD/PROFILE",
    "help": "this list",
}


def fingerprint_file(run, build, profile: Profile) -> Path:
    return paths.fingerprint_file(run.folder(build, profile))


def write_fingerprint(path: Path, fp: dict, tgt: Path, made: Path, current: set[str] | None = None) -> bool:
    """Write `fp` to `path` if it changed. A new or changed file makes `tgt` out of date for Make, except
    when `tgt` was made with a current fingerprint (its `made` record carries one of `current`, by default
    `fp`'s digest: as after `make adopt`, or a batched member's): then the file is dated just before it,
    written or not. True if written."""
    text = json.dumps(fp, indent=1, sort_keys=True) + "\n"
    written = not (path.exists() and path.read_text() == text)
    if written:
        write_text(text, path)
    if tgt.exists() and made.exists() and path.stat().st_mtime >= tgt.stat().st_mtime:
        try:
            same = json.loads(made.read_text()).get("digest") in (current or {fp["digest"]})
        except ValueError:
            same = False
        if same:
            t = tgt.stat().st_mtime - 1
            os.utime(path, (t, t))
    return written


def write_fingerprints(profile: Profile, build: str, batches: list[BatchedRun] = ()) -> None:
    for r in [*registry.all_runs(profile), *batches]:
        write_fingerprint(
            fingerprint_file(r, build, profile),
            r.fingerprint(profile),
            target(r, build, profile),
            paths.made_with_file(r.folder(build, profile)),
            {fp["digest"] for fp in fingerprints(r, profile)},
        )
    for f in registry.FIGURES.values():
        write_fingerprint(
            figure_fingerprint_file(f, build, profile),
            f.fingerprint(profile),
            figure_target(f, build, profile),
            f.made_with_file(build, profile),
        )


def figure_target(fig, build, profile: Profile) -> Path:
    return fig.target(build, profile)


def figure_fingerprint_file(fig, build, profile: Profile) -> Path:
    return paths.figures_dir(build, profile.name) / f"{fig.id}.fingerprint.json"


def slurm_args(profile: Profile, frames: int) -> str:
    r = profile.resources
    gpu = f" --gpus={r.gpus}" if r.gpus else ""
    return f"--cpus-per-task={r.cpus} --mem={r.mem_gb}G --time={r.time_limit_minutes(frames)}{gpu}"


def _rule(tgt: Path, notebook: str, params: str, deps: list[Path], slurm: str, name: str, index: str) -> list[str]:
    return [
        f"{tgt}: SLURM_ARGS = {slurm}",
        f"{tgt}: RUN_NAME = {name}",
        f"{tgt}: RUN_INDEX = {index}",
        # the notebook and the environment by content (in the fingerprint file), not by date: order-only here
        f"{tgt}: " + " ".join(str(d) for d in deps) + f" | notebooks/{notebook}.ipynb $(VENV_STAMP)",
        f"\t$(call notebook,notebooks/{notebook}.ipynb,{params})",
        "",
    ]


def batches_to_make(profile: Profile, build: str) -> list[BatchedRun]:
    """The seeds still to make (neither current in the store nor made here) of each pretraining and
    fine-tuning, grouped into one batched run per run alike but for the seed; a run left alone stays single."""
    groups: dict = {}
    for r in registry.all_runs(profile):
        if type(r) in BATCHABLE and not store.is_current(r, profile) and not made(r, build, profile):
            groups.setdefault(dataclasses.replace(r, seed=0), []).append(r)
    return [BatchedRun(tuple(sorted(g, key=lambda r: r.seed))) for g in groups.values() if len(g) > 1]


def makefile(profile: Profile, build: str, batches: list[BatchedRun] = ()) -> str:
    """Rules for every run and figure of `profile`. Each target is an executed notebook, which the
    Makefile's `notebook` macro writes last and atomically; the run's tables sit beside it. Each target
    also depends on its fingerprint file, which `write_fingerprints` rewrites only when it changes.
    A member of one of `batches` is made by its batched run, whose executed notebook becomes its target."""
    flag = " --batch-seeds" if batches else ""
    lines = [
        f"# generated by `python -m paperlib.commands.dag --profile {profile.name} --build {build}{flag}`; do not edit",
        "",
    ]
    runs = registry.all_runs(profile)
    batch_of = {m: b for b in batches for m in b.members}
    # what a figure draws each run from: its committed record where that is current (no training, no snapshot),
    # else its target here; a damaged committed run stops the DAG here, naming its file, before any run starts
    drawn_from = {
        r: store.record_file(r, profile) if store.is_current(r, profile) else target(r, build, profile) for r in runs
    }
    fingerprint_files = []
    for i, b in enumerate(batches, 1):
        fp = fingerprint_file(b, build, profile)
        fingerprint_files.append(str(fp))
        lines += _rule(
            target(b, build, profile),
            b.notebook,
            b.params(),
            [fp, *[target(n, build, profile) for n in b.needs()]],
            slurm_args(profile, b.frames(profile)),
            b.name,
            f"batch {i}/{len(batches)}",
        )
    for i, r in enumerate(runs, 1):
        fp = fingerprint_file(r, build, profile)
        fingerprint_files.append(str(fp))
        if r in batch_of:  # made by its batch: the batch's executed notebook is the one that made it
            lines += [f"{target(r, build, profile)}: {target(batch_of[r], build, profile)}", "\tcp $< $@", ""]
            continue
        lines += _rule(
            target(r, build, profile),
            r.notebook,
            r.params(),
            [fp, *[target(n, build, profile) for n in r.needs()]],
            slurm_args(profile, r.frames(profile)),
            r.name,
            f"{i}/{len(runs)}",
        )
    wholes = []
    for f in registry.FIGURES.values():
        tgt = figure_target(f, build, profile)
        fp = figure_fingerprint_file(f, build, profile)
        fingerprint_files.append(str(fp))
        if not f.part_of:
            wholes.append(str(tgt))
        lines += _rule(
            tgt,
            "figures",
            f"-p figure_id {f.id}",
            [fp, *[drawn_from[r] for r in f.runs(profile)]],
            slurm_args(profile, 0),
            f"figure {f.id}",
            "",
        )
        lines += [f".PHONY: {f.id}", f"{f.id}: {tgt}", ""]
    for d in sorted({r.domain for r in runs if isinstance(r, PretrainRun)}):
        deps = " ".join(str(target(r, build, profile)) for r in runs if isinstance(r, PretrainRun) and r.domain == d)
        lines += [f".PHONY: pretrain-{d}", f"pretrain-{d}: {deps}", ""]
    # A deleted fingerprint file makes this file out of date; make remakes an included makefile before
    # anything else, under -n too, and generating it writes every fingerprint file. So `make -n` lists
    # exactly the runs that `make` then runs (a recipe writing the files would not run under -n).
    lines += [
        "FINGERPRINTS := " + " ".join(fingerprint_files),
        "",
        "$(FINGERPRINTS):",
        "$(DAG_MK): $(FINGERPRINTS)",
        "",
    ]
    # `make all`'s figures: the wholes, not the parts drawn before them
    lines += ["WHOLE_FIGURE_TARGETS := " + " ".join(wholes), ""]
    return "\n".join(lines)


def make_help() -> str:
    """`make help`: the targets and variables, one line each, from the registry."""
    wholes = [f for f in registry.FIGURES.values() if not f.part_of]
    names = [*(f.id for f in wholes), *TOOLS, *VARIABLES, "table-A.1-<domain>", "table-A.1-<task>", "pretrain-<domain>"]
    width = 5 + max(map(len, names)) + 1
    out = ["Figures and tables (each builds just the runs it needs):"]
    out += [f"  make {f.id:<{width - 5}} {f.title}" for f in wholes]
    out += [
        f"  make {'table-A.1-<domain>':<{width - 5}} Table A.1's rows of one domain (table-A.1-walker, ...), with its "
        "verdict: a part, published before the whole",
        f"  make {'table-A.1-<task>':<{width - 5}} Table A.1's row of one task (table-A.1-walker_run, ...): a part, "
        "published before the whole",
        f"  make {'pretrain-<domain>':<{width - 5}} DIAYN pretraining of one domain (walker, quadruped, jaco)",
        "",
        "Tools:",
    ]
    out += [f"  make {t:<{width - 5}} {what}" for t, what in TOOLS.items()]
    out += ["", "Variables (make all PROFILE=medium, ...):"]
    out += [f"  {v:<{width}} {what}" for v, what in VARIABLES.items()]
    return "\n".join(out) + "\n"


README_BLOCK = ("<!-- make help -->\n```\n", "```\n<!-- /make help -->")


def readme_with_help(readme: str) -> str:
    """The README with its list of targets replaced by `make help`'s (so the two never drift)."""
    start, end = README_BLOCK
    head, rest = readme.split(start, 1)
    return head + start + make_help() + end + rest.split(end, 1)[1]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile")
    ap.add_argument("--build", default="build")
    ap.add_argument("--make-help", action="store_true", help="print `make help`")
    ap.add_argument("--update-readme", type=Path, help="rewrite the list of targets in this README")
    ap.add_argument("--batch-seeds", action="store_true", help="the seeds still to make of a run as one batched run")
    args = ap.parse_args(argv)
    if args.make_help:
        sys.stdout.write(make_help())
        return
    if args.update_readme:
        args.update_readme.write_text(readme_with_help(args.update_readme.read_text()))
        return
    try:  # an unknown profile, or a damaged committed run (store.DamagedRecord): refused before any run starts
        profile = get_profile(args.profile or "")
        batches = batches_to_make(profile, args.build) if args.batch_seeds else []
        rules = makefile(profile, args.build, batches)
    except ValueError as e:
        sys.exit(f"error: {e}")
    write_fingerprints(profile, args.build, batches)
    sys.stdout.write(rules)


if __name__ == "__main__":
    main()
