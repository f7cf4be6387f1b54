"""The DAG as Makefile rules, derived from the experiment registry (`python -m paperlib.dag`), with each
target's fingerprint file: a run re-runs when the settings or code that shape its result change, and only then."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from . import experiments, fingerprint, paths
from .config import PROFILES, Profile, get_profile
from .runs import PretrainRun, target

# The code figures are drawn by (a change there redraws figures, never re-trains).
FIGURE_CODE = ("experiments", "plots", "evaluation", "results")

# `make help`: the variables (the targets come from the registry)
VARIABLES = {
    "PROFILE": f"which profile: {' | '.join(PROFILES)} (default small)",
    "BUILD": "output folder (default build); results go to BUILD/PROFILE/",
    "RUN_THREADS": "torch threads per run (default 1: runs go in parallel, one per core)",
    "LAUNCH": "prefix for each run: empty runs here, LAUNCH=slurm submits each run with srun",
    "SRUN_EXTRA": "extra srun options with LAUNCH=slurm (partition, account, ...)",
}
TOOLS = {
    "all": "every figure and table of the profile",
    "status": "the profile's runs: done / running / interrupted / missing, and the time left",
    "report": "one HTML page with every figure and table of the profile and its provenance",
    "publish": "copy the profile's figures, tables and report into figures/, the profile in each name",
    "test": "unit tests + the tiny DAG end to end (the CI command)",
    "test-browser": "JupyterLab in headless Chromium: the notebooks run and show their plots",
    "lab": "JupyterLab with the kernel 'Python (paperlib)'",
    "bench": "update and loop throughput (benchmarks/)",
    "bench-learning": "the optimised paths learn what the plain one does",
    "test-slurm": "the tiny DAG through a throw-away one-node Slurm cluster",
    "lock": "regenerate environment.lock from requirements.in",
    "clean": "delete BUILD/PROFILE",
}


def fingerprint_file(run, build, profile: Profile) -> Path:
    return paths.fingerprint_file(run.folder(build, profile))


def figure_fingerprint(fig: experiments.Figure, profile: Profile) -> dict:
    settings = dict(figure=fig.id, bootstrap_reps=profile.bootstrap_reps, seeds=list(profile.seeds))
    code = fingerprint.code(FIGURE_CODE)
    return dict(digest=fingerprint.digest([settings, code["digest"]]), settings=settings, code=code)


def write_fingerprint(path: Path, fp: dict, tgt: Path) -> bool:
    """Write `fp` to `path` if it changed. A new or changed file makes `tgt` out of date for Make, except
    when `tgt` was made with exactly this fingerprint: then the file is dated just before it. True if written."""
    text = json.dumps(fp, indent=1, sort_keys=True) + "\n"
    if path.exists() and path.read_text() == text:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    made = paths.made_with_file(tgt.parent)
    if tgt.exists() and made.exists():
        try:
            same = json.loads(made.read_text()).get("digest") == fp["digest"]
        except ValueError:
            same = False
        if same:
            t = tgt.stat().st_mtime - 1
            os.utime(path, (t, t))
    return True


def write_fingerprints(profile: Profile, build: str) -> None:
    for r in experiments.all_runs(profile):
        write_fingerprint(fingerprint_file(r, build, profile), r.fingerprint(profile), target(r, build, profile))
    for f in experiments.FIGURES.values():
        tgt = figure_target(f, build, profile)
        write_fingerprint(figure_fingerprint_file(f, build, profile), figure_fingerprint(f, profile), tgt)


def figure_target(fig, build, profile: Profile) -> Path:
    return paths.figures_dir(build, profile.name) / f"{fig.id}.ipynb"


def figure_fingerprint_file(fig, build, profile: Profile) -> Path:
    return paths.figures_dir(build, profile.name) / f"{fig.id}.fingerprint.json"


def slurm_args(profile: Profile, frames: int) -> str:
    r = profile.resources
    gpu = f" --gpus={r.gpus}" if r.gpus else ""
    return f"--cpus-per-task={r.cpus} --mem={r.mem_gb}G --time={r.time_limit_minutes(frames)}{gpu}"


def _rule(tgt: Path, notebook: str, params: str, deps: list[Path], slurm: str, name: str, index: str) -> list[str]:
    return [f"{tgt}: SLURM_ARGS = {slurm}",
            f"{tgt}: RUN_NAME = {name}",
            f"{tgt}: RUN_INDEX = {index}",
            f"{tgt}: notebooks/{notebook}.ipynb $(VENV_STAMP)" + "".join(f" {d}" for d in deps),
            f"\t$(call notebook,notebooks/{notebook}.ipynb,{params})", ""]


def makefile(profile: Profile, build: str) -> str:
    """Rules for every run and figure of `profile`. Each target is an executed notebook, which the
    Makefile's `notebook` macro writes last and atomically; the run's tables sit beside it. Each target
    also depends on its fingerprint file, which `write_fingerprints` rewrites only when it changes."""
    lines = [f"# generated by `python -m paperlib.dag --profile {profile.name} --build {build}`; do not edit", ""]
    runs = experiments.all_runs(profile)
    fingerprints = []
    for i, r in enumerate(runs, 1):
        fp = fingerprint_file(r, build, profile)
        fingerprints.append(str(fp))
        lines += _rule(target(r, build, profile), r.notebook, r.params(),
                       [fp, *[target(n, build, profile) for n in r.needs()]],
                       slurm_args(profile, r.frames(profile)), r.name, f"{i}/{len(runs)}")
    figure_targets = []
    for f in experiments.FIGURES.values():
        tgt = figure_target(f, build, profile)
        fp = figure_fingerprint_file(f, build, profile)
        fingerprints.append(str(fp))
        figure_targets.append(str(tgt))
        lines += _rule(tgt, "figures", f"-p figure_id {f.id}",
                       [fp, *[target(r, build, profile) for r in f.runs(profile)]], slurm_args(profile, 0),
                       f"figure {f.id}", "")
        lines += [f".PHONY: {f.id}", f"{f.id}: {tgt}", ""]
    for d in sorted({r.domain for r in runs if isinstance(r, PretrainRun)}):
        deps = " ".join(str(target(r, build, profile)) for r in runs if isinstance(r, PretrainRun) and r.domain == d)
        lines += [f".PHONY: pretrain-{d}", f"pretrain-{d}: {deps}", ""]
    # a fingerprint file deleted with its run folder is written again (the run is then out of date)
    lines += ["FINGERPRINTS := " + " ".join(fingerprints), "",
              "$(FINGERPRINTS):",
              f"\t$(PY) -m paperlib.dag --profile {profile.name} --build {build} --fingerprints-only", ""]
    lines += ["FIGURE_TARGETS := " + " ".join(figure_targets), ""]
    return "\n".join(lines)


def make_help() -> str:
    """`make help`: the targets and variables, one line each, from the registry."""
    width = 22
    out = ["Figures and tables (each builds just the runs it needs):"]
    out += [f"  make {f.id:<{width - 5}} {f.title}" for f in experiments.FIGURES.values()]
    out += [f"  make {'pretrain-<domain>':<{width - 5}} DIAYN pretraining of one domain (walker, quadruped, jaco)", "",
            "Tools:"]
    out += [f"  make {t:<{width - 5}} {what}" for t, what in TOOLS.items()]
    out += ["", "Variables (make all PROFILE=medium, ...):"]
    out += [f"  {v:<{width}} {what}" for v, what in VARIABLES.items()]
    return "\n".join(out) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile")
    ap.add_argument("--build", default="build")
    ap.add_argument("--fingerprints-only", action="store_true", help="only (re)write the fingerprint files")
    ap.add_argument("--make-help", action="store_true", help="print `make help`")
    args = ap.parse_args(argv)
    if args.make_help:
        sys.stdout.write(make_help())
        return
    try:
        profile = get_profile(args.profile or "")
    except ValueError as e:
        sys.exit(f"error: {e}")
    write_fingerprints(profile, args.build)
    if not args.fingerprints_only:
        sys.stdout.write(makefile(profile, args.build))


if __name__ == "__main__":
    main()
