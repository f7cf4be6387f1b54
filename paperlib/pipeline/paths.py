"""Where every run's files live: one function per kind of output, used by the notebooks and the DAG alike."""

from __future__ import annotations

import json
from pathlib import Path

from paperlib.experiment.snapshots import snapshot_path_in


def pretrain_dir(build: str | Path, profile: str, domain: str, seed: int) -> Path:
    return Path(build) / profile / "pretrain" / domain / f"seed{seed}"


def snapshot_path(build: str | Path, profile: str, domain: str, seed: int, frame: int) -> Path:
    return snapshot_path_in(pretrain_dir(build, profile, domain, seed), frame)


def finetune_dir(
    build: str | Path, profile: str, task: str, method: str, seed: int, frames: int, snapshot_frame: int
) -> Path:
    # the snapshot it starts from (0: none) and the frame budget are part of the path: the runs of the
    # pretraining-length figure and of figure 4.3 differ from the 100k runs of figure 4.2 only there
    return (
        Path(build)
        / profile
        / "finetune"
        / task
        / method
        / f"pretrain{snapshot_frame}"
        / f"frames{frames}"
        / f"seed{seed}"
    )


def figures_dir(build: str | Path, profile: str) -> Path:
    return Path(build) / profile / "figures"


def contrastive_dir(build: str | Path, profile: str, domain: str, objective: str, seed: int) -> Path:
    return Path(build) / profile / "contrastive" / domain / objective / f"seed{seed}"


def fingerprint_file(folder: str | Path) -> Path:
    """The DAG's record of what the run in `folder` should be made with (its Make target depends on it)."""
    return Path(folder) / "settings.fingerprint.json"


def made_with_file(folder: str | Path) -> Path:
    """Written by a run when it finishes: the fingerprint of what made its result."""
    return Path(folder) / "made_with.json"


def adopted_file(folder: str | Path) -> Path:
    """Written by `make adopt`: each time the run's result was carried over a verified code change."""
    return Path(folder) / "adopted.json"


def current_adoption(folder: str | Path, digest: str | None) -> dict | None:
    """The run's last adoption if it stamped the record the run now has (`digest`, its made_with.json's);
    None for a run never adopted, made again since, or whose stamping was cut short."""
    record = adopted_file(folder)
    last = json.loads(record.read_text())[-1] if record.exists() else None
    return last if last and digest and last.get("new_digest") == digest else None
