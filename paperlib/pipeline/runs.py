"""The run kinds of the DAG: where each writes, the settings and code that shape its result, and how it runs."""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import os
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pandas as pd

from paperlib.experiment import batched, finetuning, pretraining, settings
from paperlib.experiment.methods import METHODS, get_method
from paperlib.experiment.profiles import Profile, get_profile
from paperlib.pipeline import fingerprint, launch, paths
from paperlib.pipeline.fingerprint import REPOSITORY, with_inputs
from paperlib.pipeline.outputs import provenance, read_exactly, write_json, write_run, write_table
from paperlib.rl import hardware
from paperlib.rl.contrastive import zero_shot
from paperlib.rl.envs import DOMAINS, domain_of
from paperlib.rl.hyperparameters import OBJECTIVES


def _profile(profile: str | Profile) -> Profile:
    """A notebook's profile name as the Profile it names: done where a notebook calls in (`of`, `execute`, and
    a pretraining's `folder` and `snapshot`); below, functions take the Profile."""
    return get_profile(profile) if isinstance(profile, str) else profile


def build_folder(build) -> Path:
    """Where a build folder is. A relative one is taken from the checkout's root, where make runs, also in a
    kernel that JupyterLab started in notebooks/ (a notebook's kernel runs in the notebook's folder)."""
    build = Path(build)
    if not build.is_absolute() and build.parts[:1] != ("..",) and Path.cwd() == REPOSITORY / "notebooks":
        return REPOSITORY / build
    return build


def pretrain(domain: str, seed: int, profile: Profile, out_dir, progress: bool = True, algorithm=None) -> pd.DataFrame:
    """One pretraining into `out_dir` with its fingerprint and provenance, its outputs written; returns its
    training metrics (`PretrainRun.execute` is the same under the DAG's lock and bookkeeping)."""
    PretrainRun(domain, seed)  # an unknown domain fails here, naming the valid ones
    algorithm = algorithm or pretraining.DIAYN()
    trained = pretraining.pretrain(
        domain,
        seed,
        profile,
        out_dir,
        progress,
        algorithm,
        fingerprint_of=lambda settings: fingerprint.of_run(settings, algorithm.code_modules),
        provenance=provenance(),
    )
    write_run(trained)
    return trained.metrics


def finetune(
    task: str, method: str, seed: int, profile: Profile, out_dir, snapshot=None, frames: int = 0, progress: bool = True
) -> pd.DataFrame:
    """One fine-tuning into `out_dir` with its fingerprint and provenance, its outputs written; returns its
    eval curve. `snapshot`: the pretraining snapshot file a pretrained method starts from."""
    trained = finetuning.finetune(
        task,
        get_method(method),
        seed,
        profile,
        out_dir,
        snapshot,
        frames,
        progress,
        fingerprint_of=lambda settings: fingerprint.of_run(settings, pretraining.TRAINING_CODE),
        provenance=provenance(),
    )
    write_run(trained)
    return trained.curve


# A batched run's members are made by its own module, besides the single runs' code.
BATCHED_CODE = (*pretraining.TRAINING_CODE, "experiment.batched")


def pretrain_batched(domain: str, seeds, profile: Profile, out_dirs, progress: bool = True) -> list[pd.DataFrame]:
    """DIAYN pretrainings of `seeds` as one batched run (experiment/batched.py), member k into out_dirs[k] with
    its fingerprint (settings marked batched) and provenance, each member's outputs written as a single run's;
    returns each member's training metrics."""
    PretrainRun(domain, int(seeds[0]) if len(seeds) else 0)  # an unknown domain fails here, naming the valid ones
    return [t.metrics for t in _written_members(profile, batched.pretrain_members, domain, seeds, profile, out_dirs,
                                                progress)]  # fmt: skip


def finetune_batched(
    task: str, method: str, seeds, profile: Profile, out_dirs, snapshots=None, frames: int = 0, progress: bool = True
) -> list[pd.DataFrame]:
    """Fine-tunings of `seeds` as one batched run, member k from snapshots[k] into out_dirs[k], each member's
    outputs written as a single run's; returns each member's eval curve."""
    args = (task, get_method(method), seeds, profile, out_dirs, snapshots, frames, progress)
    return [t.curve for t in _written_members(profile, batched.finetune_members, *args)]


def _written_members(profile: Profile, train_members, *args) -> list:
    """`train_members(*args)` (experiment/batched.py) with each member's fingerprint and provenance, checked for
    the profile's precision before any work; every member's outputs written, as a single run's are."""
    hardware.check_precision(profile)
    members = train_members(
        *args, fingerprint_of=lambda settings: fingerprint.of_run(settings, BATCHED_CODE), provenance=provenance()
    )
    for trained in members:
        write_run(trained)
    return members


def _finetune_settings(profile: Profile, method, frames: int, snapshot_frame: int) -> dict:
    """A fine-tuning's settings, once per version of its method's sources: a method's definition digests the
    source of its parts, which is most of the time a DAG takes to write (each run's fingerprints read it). A
    profile that cannot be hashed (one rebuilt from JSON, with lists) is read each time."""
    key = (profile, method, frames, snapshot_frame, _version(method))
    try:
        hash(key)
    except TypeError:
        return settings.finetune_settings(profile, method, frames, snapshot_frame)
    return copy.deepcopy(_cached_finetune_settings(*key))


@cache
def _cached_finetune_settings(profile: Profile, method, frames: int, snapshot_frame: int, version: tuple) -> dict:
    return settings.finetune_settings(profile, method, frames, snapshot_frame)


def _version(method) -> tuple[int, ...]:
    """The modification times of the files that hold a method's parts, and so every source its definition
    digests (a part's helpers are in its module): an edit makes its settings read anew."""
    parts = [type(method.skill_choice), method.head, method.start_from, type(method)]
    return tuple(os.stat(inspect.getsourcefile(p)).st_mtime_ns for p in parts if p is not None)


class Batchable:
    """A run kind whose seeds can be the members of a `BatchedRun`: the fingerprint such a member carries, from
    the settings its single run reads (`run_settings`)."""

    def batched_fingerprint(self, profile: Profile) -> dict:
        marked = batched.batched_settings(self.run_settings(profile))
        return with_inputs(fingerprint.of_run(marked, BATCHED_CODE), BatchedRun.notebook)


@dataclass(frozen=True)
class PretrainRun(Batchable):
    """DIAYN pretraining of one domain and seed."""

    domain: str
    seed: int
    notebook = "pretrain"

    @property
    def name(self) -> str:
        return f"pretrain {self.domain} seed {self.seed}"

    def folder(self, build, profile: str | Profile) -> Path:
        """Where the run writes (a notebook names its profile)."""
        return paths.pretrain_dir(build_folder(build), _profile(profile).name, self.domain, self.seed)

    def snapshot(self, build, profile: str | Profile, frame: int = 0) -> Path:
        """The snapshot at `frame` (0: the one at the end of pretraining, which fine-tuning loads by default; a
        notebook names its profile)."""
        profile = _profile(profile)
        return paths.snapshot_path_in(self.folder(build, profile), frame or profile.pretrain_frames)

    def result_table(self, build, profile: Profile) -> Path:
        """What `execute` returns, as its file: the training metrics."""
        return self.folder(build, profile) / "metrics.csv"

    def outputs(self, build, profile: Profile) -> list[Path]:
        """What the run must have written to be made: its metrics and every snapshot fine-tuning may load."""
        return [self.result_table(build, profile), *(self.snapshot(build, profile, f) for f in profile.snapshot_frames)]

    def params(self) -> str:
        return f"-p domain {self.domain} -p seed {self.seed}"

    def frames(self, profile: Profile) -> int:
        return profile.pretrain_frames

    def needs(self):
        return []

    def __post_init__(self):
        if self.domain not in DOMAINS:
            raise ValueError(f"unknown domain {self.domain!r}; valid domains: {', '.join(DOMAINS)}")

    def run_settings(self, profile: Profile) -> dict:
        return settings.pretrain_settings(profile, pretraining.DIAYN())

    def fingerprint(self, profile: Profile) -> dict:
        code = pretraining.DIAYN.code_modules
        return with_inputs(fingerprint.of_run(self.run_settings(profile), code), self.notebook)

    def execute(self, profile: str | Profile, build, progress: bool = True, rerun: bool = False):
        """Pretrain; returns the training metrics (read back if already `made`, unless `rerun`)."""
        profile = _profile(profile)
        return _execute(
            self,
            profile,
            build,
            rerun,
            lambda: pretrain(self.domain, self.seed, profile, self.folder(build, profile), progress),
        )


@dataclass(frozen=True)
class FinetuneRun(Batchable):
    """Fine-tuning of one method on one task for a frame budget, from the pretraining snapshot it names
    (pretrained methods; their domain's run is needed first). Build one with `FinetuneRun.of`."""

    task: str
    method: str
    seed: int
    budget: int  # fine-tuning frames
    snapshot_frame: int  # the pretraining frame of the snapshot it starts from; 0 for methods from scratch
    notebook = "finetune"

    @property
    def name(self) -> str:
        start = f", from the {self.snapshot_frame}-frame snapshot" if self.snapshot_frame else ""
        return f"finetune {self.task} {self.method} seed {self.seed} ({self.budget} frames{start})"

    def folder(self, build, profile: Profile) -> Path:
        return paths.finetune_dir(
            build_folder(build),
            profile.name,
            self.task,
            self.method,
            self.seed,
            self.budget,
            self.snapshot_frame,
        )

    def eval_table(self, build, profile: Profile) -> Path:
        return self.folder(build, profile) / "eval.csv"

    def result_table(self, build, profile: Profile) -> Path:
        """What `execute` returns, as its file: the eval curve."""
        return self.eval_table(build, profile)

    def outputs(self, build, profile: Profile) -> list[Path]:
        return [self.result_table(build, profile)]

    def params(self) -> str:
        return (
            f"-p task {self.task} -p method {self.method} -p seed {self.seed} -p frames {self.budget} "
            f"-p snapshot_frame {self.snapshot_frame} -p pretrain_if_missing False"
        )

    def frames(self, profile: Profile) -> int:
        return self.budget

    def __post_init__(self):
        domain_of(self.task), get_method(self.method)  # unknown names fail here, listing the valid ones
        if self.budget <= 0:
            raise ValueError(f"{self.name}: fine-tuning frames must be positive, got {self.budget}")
        if (self.snapshot_frame > 0) != METHODS[self.method].pretrained:
            raise ValueError(
                f"{self.name}: method {self.method!r} "
                + (
                    "starts from a snapshot: give its frame"
                    if METHODS[self.method].pretrained
                    else "starts from scratch: it has no snapshot (0)"
                )
            )

    @classmethod
    def of(
        cls, task: str, method: str, seed: int, profile: str | Profile, frames: int = 0, snapshot_frame: int = 0
    ) -> FinetuneRun:
        """The run with `frames` fine-tuning frames (0: the profile's), from the pretraining snapshot at
        `snapshot_frame` (0: the profile's last; methods from scratch have none). Bad numbers fail here,
        before any work, naming the valid choices."""
        profile = _profile(profile)
        frames, snapshot_frame = int(frames), int(snapshot_frame)
        if frames < 0:
            raise ValueError(
                f"frames must be a positive number of fine-tuning frames, or 0 for the profile's "
                f"({profile.finetune_frames} at {profile.name}); got {frames}"
            )
        if snapshot_frame and snapshot_frame not in profile.snapshot_frames:
            raise ValueError(
                f"profile {profile.name!r} has no snapshot at frame {snapshot_frame}; its snapshots: "
                f"{', '.join(map(str, profile.snapshot_frames))} (or 0: the last)"
            )
        if get_method(method).pretrained:
            snapshot_frame = snapshot_frame or profile.pretrain_frames
        elif snapshot_frame:
            raise ValueError(f"method {method!r} starts from scratch: it loads no snapshot (give 0)")
        return cls(task, method, seed, frames or profile.finetune_frames, snapshot_frame)

    def pretraining(self) -> PretrainRun | None:
        return PretrainRun(domain_of(self.task), self.seed) if METHODS[self.method].pretrained else None

    def needs(self):
        return [r for r in [self.pretraining()] if r is not None]

    def run_settings(self, profile: Profile) -> dict:
        return _finetune_settings(profile, METHODS[self.method], self.budget, self.snapshot_frame)

    def fingerprint(self, profile: Profile) -> dict:
        return with_inputs(fingerprint.of_run(self.run_settings(profile), pretraining.TRAINING_CODE), self.notebook)

    def execute(
        self,
        profile: str | Profile,
        build,
        progress: bool = True,
        pretrain_if_missing: bool = False,
        rerun: bool = False,
    ):
        """Fine-tune (after pretraining first, if asked and the pretraining is not `made`); returns the eval
        curve (read back if already `made`, unless `rerun`)."""
        profile = _profile(profile)
        pre = self.pretraining()
        snapshot = pre.snapshot(build, profile, self.snapshot_frame) if pre else None
        if pre and pretrain_if_missing and not made(pre, build, profile):
            pre.execute(profile, build, progress)
        return _execute(
            self,
            profile,
            build,
            rerun,
            lambda: finetune(
                self.task,
                self.method,
                self.seed,
                profile,
                self.folder(build, profile),
                snapshot=snapshot,
                frames=self.budget,
                progress=progress,
            ),
        )


@dataclass(frozen=True)
class BatchedRun:
    """The seeds of one domain's pretraining, or of one fine-tuning (task, method, budget, snapshot), trained as
    one batched run (experiment/batched.py). Its members are the single runs they stand for: each is written
    where its single run writes, with a batched member's fingerprint, and is current as that run would be."""

    members: tuple  # PretrainRun | FinetuneRun, alike but for the seed
    notebook = "batched"

    def __post_init__(self):
        members = self.members
        if len(members) < 2 or len({type(m) for m in members}) != 1 or type(members[0]) not in BATCHABLE:
            raise ValueError(
                "a batched run is two or more runs of one kind, of " + " or ".join(k.__name__ for k in BATCHABLE)
            )
        first = members[0]
        if any(dataclasses.replace(m, seed=first.seed) != first for m in members):
            raise ValueError(f"a batched run's members differ only in their seed: {[m.name for m in members]}")
        if len({m.seed for m in members}) != len(members):
            raise ValueError(f"a batched run's members have distinct seeds: {[m.seed for m in members]}")

    @property
    def seeds(self) -> list[int]:
        return [m.seed for m in self.members]

    @property
    def name(self) -> str:
        """'batched finetune walker_run same seeds 0,1,2 (100000 frames, from the 300000-frame snapshot)'."""
        first = self.members[0]
        before, after = first.name.split(f" seed {first.seed}", 1)
        return f"batched {before} seeds {','.join(map(str, self.seeds))}{after}"

    def folder(self, build, profile: Profile) -> Path:
        """build/<profile>/batched/<the first member's path below the profile, its seed folder named by all seeds>."""
        one = self.members[0].folder(build, profile)
        below = one.parent.relative_to(build_folder(build) / profile.name)
        return build_folder(build) / profile.name / "batched" / below / ("seeds" + "-".join(map(str, self.seeds)))

    def member_folders(self, build, profile: str | Profile) -> list[Path]:
        """Where each member writes (a notebook names its profile)."""
        return [m.folder(build, _profile(profile)) for m in self.members]

    def params(self) -> str:
        # seeds joined by '-', as in its folder's name: a comma would split make's $(call) arguments
        first, seeds = self.members[0], "-".join(map(str, self.seeds))
        if isinstance(first, PretrainRun):
            return f"-p phase pretrain -p domain {first.domain} -r seeds {seeds}"
        return (
            f"-p phase finetune -p task {first.task} -p method {first.method} -r seeds {seeds} "
            f"-p frames {first.budget} -p snapshot_frame {first.snapshot_frame}"
        )

    def frames(self, profile: Profile) -> int:
        return self.members[0].frames(profile)

    def needs(self):
        return [n for m in self.members for n in m.needs()]

    def fingerprint(self, profile: Profile) -> dict:
        """What every member carries (a member's settings do not name its seed)."""
        return self.members[0].batched_fingerprint(profile)

    @classmethod
    def of(cls, phase: str, seeds, profile: str | Profile, domain: str = "", task: str = "", method: str = "",
           frames: int = 0, snapshot_frame: int = 0) -> BatchedRun:  # fmt: skip
        """The batched run of `seeds` (a list, or separated by ',' or '-') of a pretraining (`domain`) or a fine-tuning
        (`task`, `method`, and as `FinetuneRun.of`, `frames` and `snapshot_frame`); bad input fails here."""
        profile = _profile(profile)
        seeds = [int(s) for s in (seeds.replace("-", ",").split(",") if isinstance(seeds, str) else seeds)]
        if phase == "pretrain":
            return cls(tuple(PretrainRun(domain, s) for s in seeds))
        if phase == "finetune":
            return cls(tuple(FinetuneRun.of(task, method, s, profile, frames, snapshot_frame) for s in seeds))
        raise ValueError(f"unknown phase {phase!r}; valid phases: pretrain, finetune")

    def execute(self, profile: str | Profile, build, progress: bool = True, rerun: bool = False) -> list[pd.DataFrame]:
        """Train, as one batched run, the members not `made` (all of them if `rerun`), each under its own lock, once
        the runs they need are made; returns every member's result table."""
        profile = _profile(profile)
        todo = [m for m in self.members if rerun or not made(m, build, profile)]
        if todo:
            with launch.writing(target(self, build, profile), self.name), ExitStack() as held:
                for m in todo:
                    held.enter_context(launch.writing(target(m, build, profile), m.name))
                missing = [n.name for m in todo for n in m.needs() if not _made_before(n, build, profile, float("inf"))]
                if missing:
                    raise RuntimeError(f"{self.name}: first {', '.join(missing)}, not made with the settings and code "
                                       f"it has now (`make pretrain-<domain> PROFILE={profile.name}`)")  # fmt: skip
                hardware.check_precision(profile)  # before the members' records are cleared below
                self._train(todo, profile, build, progress)
        else:
            print(f"{self.name}: every member is already made; read back", flush=True)
        return [read_exactly(m.result_table(build, profile)) for m in self.members]

    def _train(self, todo: list, profile: Profile, build, progress: bool) -> None:
        fp = self.fingerprint(profile)
        # where the launcher's lines find the members' results and checkpoints
        write_json([str(m.folder(build, profile)) for m in todo], self.folder(build, profile) / launch.MEMBERS_FILE)
        for m in todo:  # each member not made (nor carried over) until it is made again
            target(m, build, profile).unlink(missing_ok=True)
            paths.made_with_file(m.folder(build, profile)).unlink(missing_ok=True)
            paths.adopted_file(m.folder(build, profile)).unlink(missing_ok=True)
        seeds, folders = [m.seed for m in todo], [m.folder(build, profile) for m in todo]
        first = todo[0]
        if isinstance(first, PretrainRun):
            pretrain_batched(first.domain, seeds, profile, folders, progress)
        else:
            snapshots = (
                [m.pretraining().snapshot(build, profile, m.snapshot_frame) for m in todo] if first.needs() else None
            )
            finetune_batched(first.task, first.method, seeds, profile, folders, snapshots, first.budget, progress)
        for m in todo:
            write_json(fp, paths.made_with_file(m.folder(build, profile)))


BATCHABLE = (PretrainRun, FinetuneRun)  # DIAYN and the fine-tuning methods: the kinds with a DDPG agent


@dataclass(frozen=True)
class ContrastiveRun:
    """Method B: reward-free pretraining of one objective, then zero-shot evaluation on the domain's tasks."""

    domain: str
    objective: str
    seed: int
    notebook = "contrastive"

    @property
    def name(self) -> str:
        return f"contrastive {self.domain} {self.objective} seed {self.seed}"

    def __post_init__(self):
        if self.domain not in DOMAINS:
            raise ValueError(f"unknown domain {self.domain!r}; valid domains: {', '.join(DOMAINS)}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {self.objective!r}; valid objectives: {', '.join(OBJECTIVES)}")

    def folder(self, build, profile: Profile) -> Path:
        return paths.contrastive_dir(build_folder(build), profile.name, self.domain, self.objective, self.seed)

    def snapshot(self, build, profile: Profile) -> Path:
        return paths.snapshot_path_in(self.folder(build, profile), profile.pretrain_frames)

    def zero_shot_table(self, build, profile: Profile) -> Path:
        return self.folder(build, profile) / "zero_shot.csv"

    def result_table(self, build, profile: Profile) -> Path:
        """What `execute` returns, as its file: the zero-shot table."""
        return self.zero_shot_table(build, profile)

    def outputs(self, build, profile: Profile) -> list[Path]:
        return [self.result_table(build, profile), self.snapshot(build, profile)]

    def params(self) -> str:
        return f"-p domain {self.domain} -p objective {self.objective} -p seed {self.seed}"

    def frames(self, profile: Profile) -> int:
        return profile.pretrain_frames

    def needs(self):
        return []

    def _algorithm(self):
        return pretraining.ContrastivePretraining(self.objective)

    def fingerprint(self, profile: Profile) -> dict:
        algorithm = self._algorithm()
        read = dict(
            **settings.pretrain_settings(algorithm.adjust(profile), algorithm), zero_shot_episodes=profile.eval_episodes
        )
        return with_inputs(
            fingerprint.of_run(read, (*algorithm.code_modules, "rl.contrastive.zero_shot")), self.notebook
        )

    def execute(self, profile: str | Profile, build, progress: bool = True, rerun: bool = False):
        """Pretrain, then the zero-shot table on every task of the domain; returns the table (read back if
        already `made`, unless `rerun`)."""
        profile = _profile(profile)

        def train():
            pretrain(self.domain, self.seed, profile, self.folder(build, profile), progress, self._algorithm())
            table = zero_shot.zero_shot_table(
                self.snapshot(build, profile), self.domain, self.seed, profile.eval_episodes
            )
            write_table(table, self.zero_shot_table(build, profile))
            return table

        return _execute(self, profile, build, rerun, train)


def made(run, build, profile: Profile) -> bool:
    """Whether the run's outputs are there, made (or carried over by `make adopt`) with the settings and code it
    has now, and after the runs it needs, themselves made so and not being made again, last wrote their
    results. (A pretraining made again while a fine-tuning from it ran, and finished first, is not told
    apart: nothing records when a run started.)"""
    try:
        if not all(f.exists() for f in run.outputs(build, profile)):
            return False
        record = json.loads(paths.made_with_file(run.folder(build, profile)).read_text())
        ended = run.result_table(build, profile).stat().st_mtime
    except (OSError, ValueError):  # missing, or being rewritten now
        return False
    return (
        isinstance(record, dict)
        and record.get("digest") == fingerprint_like(run, profile, record)["digest"]
        and all(_made_before(n, build, profile, ended) for n in run.needs())
    )


def fingerprints(run, profile: Profile) -> list[dict]:
    """The fingerprints a made run may carry and be current: its single run's, and for a kind that can be
    batched, a batched member's (a figure may mix the two; each run's record says which it is)."""
    return [
        run.fingerprint(profile),
        *([run.batched_fingerprint(profile)] if isinstance(run, Batchable) else []),
    ]


def fingerprint_like(run, profile: Profile, recorded: dict) -> dict:
    """Of the run's `fingerprints`, the one a made_with record `recorded` is judged against: the one it carries,
    if current; else the batched one for a member made batched, and the single run's for any other."""
    candidates = fingerprints(run, profile)
    for fp in candidates:
        if fp["digest"] == recorded.get("digest"):
            return fp
    made_batched = bool((recorded.get("settings") or {}).get(batched.BATCHED_SETTING))
    return candidates[-1] if made_batched and len(candidates) > 1 else candidates[0]


def _made_before(need, build, profile: Profile, ended: float) -> bool:
    """A run's need: made, not being made again now, and its results written by `ended`."""
    try:
        return (
            launch.holder(target(need, build, profile)) is None
            and made(need, build, profile)
            and need.result_table(build, profile).stat().st_mtime <= ended
        )
    except OSError:
        return False


def _execute(run, profile: Profile, build, rerun: bool, train):
    """The run's result table. Under make, `train()`'s, under the lock make's launcher holds: make decided the
    run is to be made. In a notebook, read back (saying so) if the run is `made` and not `rerun`; else trained
    under the run's lock (a run another process writes is refused, naming it), once the runs it needs are
    made, with make's target deleted first (what is written now is not what that target was made with: make
    re-runs it and what follows)."""
    tgt = target(run, build, profile)
    if not rerun and not launch.held_here(tgt):
        table = _read_back(run, build, profile)
        if table is not None:
            return table
    with launch.writing(tgt, run.name) as under_make:
        if not under_make:
            table = None if rerun else _read_back(run, build, profile, lock_held=True)  # made by another just now
            if table is not None:
                return table
            missing = [n.name for n in run.needs() if not _made_before(n, build, profile, float("inf"))]
            if missing:
                goals = " ".join(f"pretrain-{n.domain}" for n in run.needs())
                raise RuntimeError(
                    f"{run.name}: first {' and '.join(missing)}, which is being made, or not made with the "
                    f"settings and code it has now: `make {goals} PROFILE={profile.name}`, or pretrain_if_missing=True"
                )
            tgt.unlink(missing_ok=True)
        hardware.check_precision(profile)  # before any work: bf16 on a CPU that emulates it would crawl
        with _recording(run, profile, build):
            return train()


def _read_back(run, build, profile: Profile, lock_held: bool = False) -> pd.DataFrame | None:
    """A made run's result table, read without its lock unless this process holds it (`lock_held`), so that a
    read-only build folder can be read and two kernels read one run at once; None if it is not made or is
    being written, or was rewritten while read (a writer deletes made_with.json before anything else, and
    every write is a rename: the same record file before and after is the same run)."""
    record = paths.made_with_file(run.folder(build, profile))

    def identity(st):
        return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns

    try:
        before = identity(record.stat())
        being_written = not lock_held and launch.holder(target(run, build, profile)) is not None
        if being_written or not made(run, build, profile):
            return None
        table = read_exactly(run.result_table(build, profile))
        if identity(record.stat()) != before:
            return None
    except (OSError, ValueError):  # its record deleted: a writer has started
        return None
    print(
        f"{run.name}: already made with these settings and code; its results are read from "
        f"{run.folder(build, profile)} (rerun=True trains it again)",
        flush=True,
    )
    return table


@contextmanager
def _recording(run, profile: Profile, build):
    """Around a run: its fingerprint, taken before it starts, is written to made_with.json once it succeeded."""
    fp = run.fingerprint(profile)
    record = paths.made_with_file(run.folder(build, profile))
    record.unlink(missing_ok=True)  # a result being remade is not yet made with anything
    paths.adopted_file(run.folder(build, profile)).unlink(missing_ok=True)  # nor carried over from anything
    yield
    write_json(fp, record)


def target(run, build, profile: Profile) -> Path:
    """The run's Make target: its executed notebook, written last."""
    return run.folder(build, profile) / f"{run.notebook}.ipynb"
