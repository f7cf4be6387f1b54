"""What shapes a run's result, as data: the settings each kind of run reads, and how two settings differ."""

from __future__ import annotations

import dataclasses

from paperlib.experiment.methods import Method
from paperlib.experiment.profiles import Profile

RUN_SETTINGS = ("replay_capacity", "seed_frames", "eval_every", "eval_episodes")


def pretrain_settings(profile: Profile, algorithm) -> dict:
    """The settings a pretraining run reads (the rest of the profile cannot change its result)."""
    return dict(
        algorithm=algorithm.name,
        **algorithm.settings(profile),
        **{k: getattr(profile, k) for k in RUN_SETTINGS},
        pretrain_frames=profile.pretrain_frames,
        snapshot_frames=list(algorithm.snapshot_frames(profile)),
    )


def finetune_settings(profile: Profile, method: Method, frames: int, snapshot_frame: int) -> dict:
    """The settings a fine-tuning run reads: the agent's, the run's, its method's definition and the frame of
    the pretraining snapshot it starts from (0: none)."""
    return dict(
        agent=dataclasses.asdict(profile.agent),
        **{k: getattr(profile, k) for k in RUN_SETTINGS},
        **{k: getattr(profile, k) for k in method.skill_choice.profile_settings},
        frames=frames,
        snapshot_frame=snapshot_frame,
        method=method.definition(),
    )


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def differences(then: dict, now: dict) -> list[str]:
    """'key: then -> now' for every setting that differs (nested dicts flattened with dots)."""
    a, b = flatten(then), flatten(now)
    missing = object()
    return [
        f"{k}: {a.get(k, '(absent)')!r} then, {b.get(k, '(absent)')!r} now"
        for k in sorted(set(a) | set(b))
        if a.get(k, missing) != b.get(k, missing)
    ]
