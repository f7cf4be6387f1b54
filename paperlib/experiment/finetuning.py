"""Fine-tuning on a task reward by a method of thesis Table 3.1: its agent, its skills, and the run."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from paperlib.experiment.methods import Method
from paperlib.experiment.pretraining import DIAYN
from paperlib.experiment.profiles import Profile
from paperlib.experiment.settings import finetune_settings
from paperlib.experiment.snapshots import load_snapshot
from paperlib.experiment.training import Run, Setup, Trained, seed_everything, train
from paperlib.rl import envs
from paperlib.rl.agents import DDPGAgent, resolve_device
from paperlib.rl.checkpoint import check_writable
from paperlib.rl.rollouts import eval_seed, evaluate
from paperlib.rl.skills import FixedSkill, one_hot


def finetune_agent(task: str, method: Method, snapshot: dict | None, profile: Profile, device: str | None = None):
    """The agent that fine-tunes `method` on `task`: its head, its meta width, and the weights it starts
    from (`snapshot`, a loaded pretraining snapshot, for the pretrained methods; None otherwise)."""
    cfg = profile.agent
    obs_dim, action_dim = envs.dims(task)
    if snapshot is not None and snapshot["obs_dim"] != obs_dim:
        raise ValueError(f"the snapshot expects observations of size {snapshot['obs_dim']}, {task} gives {obs_dim}")
    agent = DDPGAgent(
        obs_dim,
        action_dim,
        cfg,
        meta_dim=method.meta_dim(cfg.skill_dim),
        head=method.make_head(obs_dim, cfg.skill_dim, cfg.hidden_dim),
        device=device or resolve_device(),
    )
    if method.pretrained:
        method.start_from(agent, snapshot)
        agent.build_optimisers()  # fresh Adam state for the loaded weights
    return agent


def finetune(
    task: str,
    method: Method,
    seed: int,
    profile: Profile,
    out_dir,
    snapshot=None,
    frames: int | None = None,
    progress: bool = True,
    fingerprint_of=None,
    provenance: dict | None = None,
) -> Trained:
    """Fine-tune on `task`'s reward with a Table 3.1 method, from the pretraining snapshot file `snapshot`
    (pretrained methods). From the caller (pipeline/runs.py): `fingerprint_of(settings)`, the run's
    fingerprint (what its checkpoints carry and a resume checks; None: none), and `provenance`."""
    # the run kind checked the task, the method and its snapshot's frame (pipeline/runs.py); what is left to
    # check, the snapshot file itself, comes before any work
    frames = profile.finetune_frames if not frames else int(frames)
    snap = None
    if method.pretrained:
        if snapshot is None:
            raise ValueError(f"method {method.name!r} starts from a pretraining snapshot; pass snapshot=")
        snap = load_snapshot(snapshot, task, profile, DIAYN())
    out_dir = Path(out_dir)
    check_writable(out_dir)
    settings = finetune_settings(profile, method, frames, snap["frame"] if snap else 0)
    fp = fingerprint_of(settings) if fingerprint_of else {}
    s = setup_finetune(task, method, seed, profile, out_dir, frames, snap, snapshot, fp, provenance)
    return train(s.run, s.env, s.eval_env, s.agent, s.schedule, s.eval_schedule, s.rng, progress=progress)


def setup_finetune(
    task: str,
    method: Method,
    seed: int,
    profile: Profile,
    out_dir: Path,
    frames: int,
    snap: dict | None,
    snapshot_file,
    fingerprint: dict,
    provenance: dict | None,
) -> Setup:
    """One fine-tuning seeded and set up: `snap` the loaded pretraining snapshot (None: a method that starts
    from scratch), read from `snapshot_file`, whose bytes the run records."""
    rng = seed_everything(seed)
    env, eval_env = envs.make_env(task, seed), envs.make_env(task, eval_seed(seed))
    agent = finetune_agent(task, method, snap, profile)
    run = Run(
        "finetune",
        task,
        method.name,
        seed,
        profile,
        frames,
        out_dir,
        snapshot_frame=snap["frame"] if snap else 0,
        fingerprint=fingerprint,
        provenance=provenance or {},
    )
    if snap is not None:
        run.info["snapshot"] = str(snapshot_file)
        run.info["snapshot_fingerprint"] = snap.get("fingerprint")
        # its bytes: a snapshot made again under the same settings and code has the same fingerprint
        run.info["snapshot_sha256"] = hashlib.sha256(Path(snapshot_file).read_bytes()).hexdigest()

    def best_skill() -> int:
        return select_best_skill(agent, eval_env, profile.agent.skill_dim, profile.orig_diayn_select_episodes, run)

    schedule, eval_schedule = method.skill_choice.schedules(
        profile.agent.skill_dim, profile.agent.skill_every, rng, np.random.default_rng(eval_seed(seed)), best_skill
    )
    return Setup(run, env, eval_env, agent, schedule, eval_schedule, rng)


def select_best_skill(agent: DDPGAgent, env, skill_dim: int, episodes: int, run: Run) -> int:
    """Original DIAYN: evaluate every skill on the task reward and keep the best.

    These steps are not counted in the run's frames (as in the thesis); run.json records them.
    """
    returns = []
    for k in range(skill_dim):
        returns.append(float(evaluate(env, agent, FixedSkill(one_hot(k, skill_dim)), episodes).mean()))
    best = int(np.argmax(returns))
    run.info["skill_selection"] = dict(
        returns=returns, best=best, uncounted_frames=skill_dim * episodes * env.episode_length
    )
    return best
