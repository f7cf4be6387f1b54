"""The experiment plan: which runs each figure needs, written out as Makefile rules (`python -m paperlib.dag`)."""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from . import paths
from .config import Profile, get_profile
from .envs import TASKS, domain_of
from .methods import METHODS


@dataclass(frozen=True)
class PretrainRun:
    """DIAYN pretraining of one domain and seed."""

    domain: str
    seed: int
    notebook = "pretrain"

    def folder(self, build, profile: Profile) -> Path:
        return paths.pretrain_dir(build, profile.name, self.domain, self.seed)

    def params(self) -> str:
        return f"-p domain {self.domain} -p seed {self.seed}"

    def frames(self, profile: Profile) -> int:
        return profile.pretrain_frames

    def needs(self):
        return []


@dataclass(frozen=True)
class FinetuneRun:
    """Fine-tuning of one method on one task for a frame budget; pretrained methods need their domain's run."""

    task: str
    method: str
    seed: int
    budget: int  # fine-tuning frames
    notebook = "finetune"

    def folder(self, build, profile: Profile) -> Path:
        return paths.finetune_dir(build, profile.name, self.task, self.method, self.seed, self.budget)

    def params(self) -> str:
        return (f"-p task {self.task} -p method {self.method} -p seed {self.seed} -p frames {self.budget} "
                f"-p pretrain_if_missing False")

    def frames(self, profile: Profile) -> int:
        return self.budget

    def needs(self):
        return [PretrainRun(domain_of(self.task), self.seed)] if METHODS[self.method].pretrained else []


@dataclass(frozen=True)
class ContrastiveRun:
    """Method B: reward-free pretraining of one objective, then zero-shot evaluation on the domain's tasks."""

    domain: str
    objective: str
    seed: int
    notebook = "contrastive"

    def folder(self, build, profile: Profile) -> Path:
        return paths.contrastive_dir(build, profile.name, self.domain, self.objective, self.seed)

    def params(self) -> str:
        return f"-p domain {self.domain} -p objective {self.objective} -p seed {self.seed}"

    def frames(self, profile: Profile) -> int:
        return profile.pretrain_frames

    def needs(self):
        return []


def target(run, build, profile: Profile) -> Path:
    """The run's Make target: its executed notebook, written last."""
    return run.folder(build, profile) / f"{run.notebook}.ipynb"


def eval_table(build, profile: Profile, run: FinetuneRun) -> Path:
    return run.folder(build, profile) / "eval.csv"


def zero_shot_table(build, profile: Profile, run: ContrastiveRun) -> Path:
    return run.folder(build, profile) / "zero_shot.csv"


FIGURE_4_3_METHODS = ("same", "simple", "scratch_ctrl", "diayn_ctrl")
TWELVE_TASK_METHODS = ("same", "urlb_diayn", "ddpg")  # ddpg from scratch is the floor
CONTRASTIVE_OBJECTIVES = ("nce", "fb")
CONTRASTIVE_DOMAIN = "walker"


def _runs_4_2(p: Profile):
    return [FinetuneRun("walker_run", m, s, p.finetune_frames) for m in METHODS for s in p.seeds]


def _runs_4_3(p: Profile):
    return [FinetuneRun("walker_run", m, s, p.long_finetune_frames) for m in FIGURE_4_3_METHODS for s in p.seeds]


def _runs_12_tasks(p: Profile):
    return [FinetuneRun(t, m, s, p.finetune_frames) for t in TASKS for m in TWELVE_TASK_METHODS for s in p.seeds]


def _runs_contrastive(p: Profile):
    tasks = [t for t, d in TASKS.items() if d == CONTRASTIVE_DOMAIN]
    return ([ContrastiveRun(CONTRASTIVE_DOMAIN, o, s) for o in CONTRASTIVE_OBJECTIVES for s in p.seeds]
            + [FinetuneRun(t, "same", s, p.finetune_frames) for t in tasks for s in p.seeds])


# figure id -> the runs it is drawn from
FIGURES = {
    "figure-4.2": _runs_4_2,
    "figure-4.3": _runs_4_3,
    "figure-4.4": _runs_12_tasks,
    "table-A.1": _runs_12_tasks,
    "table-3.1": lambda p: [],
    "figure-contrastive": _runs_contrastive,
}


def get_figure_runs(figure_id: str, profile: Profile) -> list:
    if figure_id not in FIGURES:
        raise ValueError(f"unknown figure {figure_id!r}; valid figures: {', '.join(FIGURES)}")
    return FIGURES[figure_id](profile)


def slurm_args(profile: Profile, frames: int) -> str:
    r = profile.resources
    gpu = f" --gpus={r.gpus}" if r.gpus else ""
    return f"--cpus-per-task={r.cpus} --mem={r.mem_gb}G --time={r.time_limit_minutes(frames)}{gpu}"


def all_runs(profile: Profile) -> list:
    """Every run of every figure, each once, the runs they need included, in a stable order."""
    seen, order = set(), []

    def visit(run):
        for need in run.needs():
            visit(need)
        if run not in seen:
            seen.add(run)
            order.append(run)

    for f in FIGURES:
        for r in get_figure_runs(f, profile):
            visit(r)
    return order


def _rule(tgt: Path, notebook: str, params: str, deps: list[Path], slurm: str) -> list[str]:
    return [f"{tgt}: SLURM_ARGS = {slurm}",
            f"{tgt}: notebooks/{notebook}.ipynb $(VENV_STAMP)" + "".join(f" {d}" for d in deps),
            f"\t$(call notebook,notebooks/{notebook}.ipynb,{params})", ""]


def makefile(profile: Profile, build: str) -> str:
    """Rules for every run and figure of `profile`. Each target is an executed notebook, which the
    Makefile's `notebook` macro writes last and atomically; the run's tables sit beside it."""
    lines = [f"# generated by `python -m paperlib.dag --profile {profile.name} --build {build}`; do not edit", ""]
    runs = all_runs(profile)
    for r in runs:
        lines += _rule(target(r, build, profile), r.notebook, r.params(),
                       [target(n, build, profile) for n in r.needs()], slurm_args(profile, r.frames(profile)))
    figure_targets = []
    for f in FIGURES:
        tgt = paths.figures_dir(build, profile.name) / f"{f}.ipynb"
        figure_targets.append(str(tgt))
        lines += _rule(tgt, "figures", f"-p figure_id {f}",
                       [target(r, build, profile) for r in get_figure_runs(f, profile)], slurm_args(profile, 0))
        lines += [f".PHONY: {f}", f"{f}: {tgt}", ""]
    for d in sorted({r.domain for r in runs if isinstance(r, PretrainRun)}):
        deps = " ".join(str(target(r, build, profile)) for r in runs if isinstance(r, PretrainRun) and r.domain == d)
        lines += [f".PHONY: pretrain-{d}", f"pretrain-{d}: {deps}", ""]
    lines += ["FIGURE_TARGETS := " + " ".join(figure_targets), ""]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--build", default="build")
    args = ap.parse_args(argv)
    try:
        profile = get_profile(args.profile)
    except ValueError as e:
        sys.exit(f"error: {e}")
    sys.stdout.write(makefile(profile, args.build))


if __name__ == "__main__":
    main()
