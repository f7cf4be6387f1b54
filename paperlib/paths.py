"""Where every run's files live: one function per kind of output, used by the notebooks and the DAG alike."""
from __future__ import annotations

from pathlib import Path


def pretrain_dir(build: str | Path, profile: str, domain: str, seed: int) -> Path:
    return Path(build) / profile / "pretrain" / domain / f"seed{seed}"


def snapshot_path(build: str | Path, profile: str, domain: str, seed: int, frame: int) -> Path:
    return pretrain_dir(build, profile, domain, seed) / f"snapshot_{frame}.pt"


def finetune_dir(build: str | Path, profile: str, task: str, method: str, seed: int, frames: int) -> Path:
    # the frame budget is part of the path: figure 4.3's long runs and the 100k runs differ only there
    return Path(build) / profile / "finetune" / task / method / f"frames{frames}" / f"seed{seed}"


def figures_dir(build: str | Path, profile: str) -> Path:
    return Path(build) / profile / "figures"


def contrastive_dir(build: str | Path, profile: str, domain: str, objective: str, seed: int) -> Path:
    return Path(build) / profile / "contrastive" / domain / objective / f"seed{seed}"
