"""The run kinds of the DAG: where each writes, the settings and code that shape its result, and how it runs."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from . import paths
from .config import OBJECTIVES, Profile, get_profile
from .envs import DOMAINS, domain_of
from .fingerprint import with_inputs
from .methods import METHODS, get_method
from .results import write_json

# training (torch, the simulator) is imported inside the functions that need it: the DAG generator
# reads the run kinds' paths without it.


def _profile(profile: str | Profile) -> Profile:
    return get_profile(profile) if isinstance(profile, str) else profile


def _training():
    from . import training

    return training


@dataclass(frozen=True)
class PretrainRun:
    """DIAYN pretraining of one domain and seed."""

    domain: str
    seed: int
    notebook = "pretrain"

    @property
    def name(self) -> str:
        return f"pretrain {self.domain} seed {self.seed}"

    def folder(self, build, profile: str | Profile) -> Path:
        return paths.pretrain_dir(build, _profile(profile).name, self.domain, self.seed)

    def snapshot(self, build, profile: str | Profile, frame: int = 0) -> Path:
        """The snapshot at `frame` (0: the one at the end of pretraining, which fine-tuning loads by default)."""
        profile = _profile(profile)
        return paths.snapshot_path(build, profile.name, self.domain, self.seed, frame or profile.pretrain_frames)

    def params(self) -> str:
        return f"-p domain {self.domain} -p seed {self.seed}"

    def frames(self, profile: str | Profile) -> int:
        return _profile(profile).pretrain_frames

    def needs(self):
        return []

    def __post_init__(self):
        if self.domain not in DOMAINS:
            raise ValueError(f"unknown domain {self.domain!r}; valid domains: {', '.join(DOMAINS)}")

    def fingerprint(self, profile: str | Profile) -> dict:
        t, profile = _training(), _profile(profile)
        algorithm = t.DIAYN()
        return with_inputs(
            t.run_fingerprint(t.pretrain_settings(profile, algorithm), algorithm.code_modules), self.notebook
        )

    def execute(self, profile: str | Profile, build, progress: bool = True):
        """Pretrain; returns the training metrics."""
        profile = _profile(profile)
        with _recording(self, profile, build):
            return _training().pretrain(self.domain, self.seed, profile, self.folder(build, profile), progress)


@dataclass(frozen=True)
class FinetuneRun:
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

    def folder(self, build, profile: str | Profile) -> Path:
        return paths.finetune_dir(
            build, _profile(profile).name, self.task, self.method, self.seed, self.budget, self.snapshot_frame
        )

    def eval_table(self, build, profile: str | Profile) -> Path:
        return self.folder(build, profile) / "eval.csv"

    def params(self) -> str:
        return (
            f"-p task {self.task} -p method {self.method} -p seed {self.seed} -p frames {self.budget} "
            f"-p snapshot_frame {self.snapshot_frame} -p pretrain_if_missing False"
        )

    def frames(self, profile: str | Profile) -> int:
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

    def fingerprint(self, profile: str | Profile) -> dict:
        t, profile = _training(), _profile(profile)
        fp = t.run_fingerprint(
            t.finetune_settings(profile, METHODS[self.method], self.budget, self.snapshot_frame), t.TRAINING_CODE
        )
        return with_inputs(fp, self.notebook)

    def execute(self, profile: str | Profile, build, progress: bool = True, pretrain_if_missing: bool = False):
        """Fine-tune (after pretraining first, if asked and its snapshot is missing); returns the eval curve."""
        profile = _profile(profile)
        pre = self.pretraining()
        snapshot = pre.snapshot(build, profile, self.snapshot_frame) if pre else None
        if pre and pretrain_if_missing and not snapshot.exists():
            pre.execute(profile, build, progress)
        with _recording(self, profile, build):
            return _training().finetune(
                self.task,
                self.method,
                self.seed,
                profile,
                self.folder(build, profile),
                snapshot=snapshot,
                frames=self.budget,
                progress=progress,
            )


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

    def folder(self, build, profile: str | Profile) -> Path:
        return paths.contrastive_dir(build, _profile(profile).name, self.domain, self.objective, self.seed)

    def snapshot(self, build, profile: str | Profile) -> Path:
        return paths.snapshot_path_in(self.folder(build, profile), _profile(profile).pretrain_frames)

    def zero_shot_table(self, build, profile: str | Profile) -> Path:
        return self.folder(build, profile) / "zero_shot.csv"

    def params(self) -> str:
        return f"-p domain {self.domain} -p objective {self.objective} -p seed {self.seed}"

    def frames(self, profile: str | Profile) -> int:
        return _profile(profile).pretrain_frames

    def needs(self):
        return []

    def _algorithm(self):
        from .contrastive_agent import ContrastivePretraining

        return ContrastivePretraining(self.objective)

    def fingerprint(self, profile: str | Profile) -> dict:
        t, algorithm, profile = _training(), self._algorithm(), _profile(profile)
        settings = dict(
            **t.pretrain_settings(algorithm.adjust(profile), algorithm), zero_shot_episodes=profile.eval_episodes
        )
        return with_inputs(t.run_fingerprint(settings, (*algorithm.code_modules, "zero_shot")), self.notebook)

    def execute(self, profile: str | Profile, build, progress: bool = True):
        """Pretrain, then the zero-shot table on every task of the domain; returns the table."""
        profile = _profile(profile)
        from . import zero_shot

        out = self.folder(build, profile)
        with _recording(self, profile, build):
            _training().pretrain(self.domain, self.seed, profile, out, progress, algorithm=self._algorithm())
            return zero_shot.zero_shot_table(
                self.snapshot(build, profile),
                self.domain,
                self.seed,
                profile.eval_episodes,
                self.zero_shot_table(build, profile),
            )


@contextmanager
def _recording(run, profile: Profile, build):
    """Around a run: its fingerprint, taken before it starts, is written to made_with.json once it succeeded."""
    fp = run.fingerprint(profile)
    made = paths.made_with_file(run.folder(build, profile))
    made.unlink(missing_ok=True)  # a result being remade is not yet made with anything
    paths.adopted_file(run.folder(build, profile)).unlink(missing_ok=True)  # nor carried over from anything
    yield
    write_json(fp, made)


def target(run, build, profile: str | Profile) -> Path:
    """The run's Make target: its executed notebook, written last."""
    return run.folder(build, profile) / f"{run.notebook}.ipynb"
