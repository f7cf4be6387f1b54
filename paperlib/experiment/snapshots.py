"""Pretraining snapshots: their file name, written whole, and loaded only if they fit the task and profile."""

from __future__ import annotations

from pathlib import Path

import torch

from paperlib.experiment.profiles import Profile
from paperlib.experiment.settings import differences, pretrain_settings
from paperlib.rl import envs
from paperlib.rl.checkpoint import atomic_write


def snapshot_path_in(run_folder: str | Path, frame: int) -> Path:
    """The one rule for a snapshot's file name, in its run's folder."""
    return Path(run_folder) / f"snapshot_{frame}.pt"


def write_snapshot(run_folder: Path, frame: int, snapshot: dict) -> Path:
    return atomic_write(snapshot_path_in(run_folder, frame), lambda tmp: torch.save(snapshot, tmp))


def load_snapshot(path, task: str, profile: Profile, algorithm) -> dict:
    """Load a pretraining snapshot of `algorithm` and check it fits `task` and `profile`; errors say what is
    wrong and which `make` target rebuilds it."""
    path = Path(path)
    domain = envs.domain_of(task)
    rebuild = f"`make pretrain-{domain} PROFILE={profile.name}`"
    if not path.exists():
        there = sorted(p.name for p in path.parent.glob("snapshot_*.pt")) if path.parent.exists() else []
        raise FileNotFoundError(
            f"pretraining snapshot {path} does not exist"
            + (f" (that folder has: {', '.join(there)})" if there else " (nor does any snapshot in its folder)")
            + f". Build it first, e.g. {rebuild}."
        )
    try:
        snap = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(snap, dict) or "domain" not in snap:
            raise ValueError("not a pretraining snapshot")
    except Exception as e:  # truncated, corrupted or foreign file
        raise ValueError(
            f"pretraining snapshot {path} is damaged and cannot be read ({type(e).__name__}: "
            f"{' '.join(str(e).split())[:200]}). Delete it and rebuild it with {rebuild}."
        ) from e
    if snap["domain"] != domain:
        raise ValueError(f"snapshot {path} is of domain {snap['domain']!r}, but task {task!r} is of domain {domain!r}")
    expected = pretrain_settings(profile, algorithm)
    if "settings" not in snap:
        raise ValueError(
            f"snapshot {path} records no settings (written by an older paperlib); rebuild it with {rebuild}"
        )
    diff = differences(snap["settings"], expected)
    if diff:
        raise ValueError(
            f"snapshot {path} was pretrained under other settings than profile {profile.name!r} "
            f"now has: {'; '.join(diff)}. Rebuild it with {rebuild}."
        )
    return snap
