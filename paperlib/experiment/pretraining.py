"""Reward-free pretraining: one protocol for its algorithms (DIAYN, Method B's contrastive objectives), one entry point."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Protocol

import numpy as np

from paperlib.experiment.profiles import Profile
from paperlib.experiment.settings import pretrain_settings
from paperlib.experiment.snapshots import write_snapshot
from paperlib.experiment.training import Run, Setup, Trained, seed_everything, train
from paperlib.rl import envs
from paperlib.rl.agents import DDPGAgent, resolve_device
from paperlib.rl.checkpoint import check_writable
from paperlib.rl.contrastive.agent import ContrastiveAgent, sample_rho
from paperlib.rl.contrastive.objectives import OBJECTIVES
from paperlib.rl.rollouts import eval_seed
from paperlib.rl.skills import Schedule, UniformOneHot, UniformSphere

# The code a DIAYN or fine-tuning run executes, as modules of paperlib (the contrastive algorithm adds its own).
TRAINING_CODE = ("experiment.pretraining", "experiment.finetuning")


class PretrainingAlgorithm(Protocol):
    """What `pretrain` asks of an algorithm: its name and settings, its agent and skill schedules, and what
    its snapshots hold."""

    name: str
    code_modules: tuple[str, ...]  # the paperlib modules whose source shapes its runs (their fingerprints)

    def adjust(self, profile: Profile) -> Profile: ...
    def settings(self, profile: Profile) -> dict: ...
    def snapshot_frames(self, profile: Profile) -> tuple[int, ...]: ...
    def make_agent(self, env, profile: Profile): ...
    def schedules(self, profile: Profile, rng, eval_rng) -> tuple[Schedule, Schedule]: ...
    def snapshot(self, agent, replay, frame: int, seed: int) -> dict: ...


class DIAYN:
    """Reward-free DIAYN on a DDPG agent: a uniform one-hot skill, resampled every `skill_every` steps."""

    name = "diayn"
    code_modules = TRAINING_CODE

    def adjust(self, profile: Profile) -> Profile:
        return profile

    def settings(self, profile: Profile) -> dict:
        return dict(agent=dataclasses.asdict(profile.agent))

    def snapshot_frames(self, profile: Profile) -> tuple[int, ...]:
        return profile.snapshot_frames

    def make_agent(self, env, profile: Profile):
        cfg = profile.agent
        return DDPGAgent(env.obs_dim, env.action_dim, cfg, meta_dim=cfg.skill_dim, diayn=True, device=resolve_device())

    def schedules(self, profile: Profile, rng, eval_rng):
        cfg = profile.agent
        return UniformOneHot(cfg.skill_dim, cfg.skill_every, rng), UniformOneHot(
            cfg.skill_dim, cfg.skill_every, eval_rng
        )

    def snapshot(self, agent, replay, frame: int, seed: int) -> dict:
        return dict(
            agent_config=dataclasses.asdict(agent.cfg),
            actor=agent.actor.state_dict(),
            critic=agent.critic.state_dict(),
            discriminator=agent.discriminator.state_dict(),
        )


class ContrastivePretraining:
    """Method B's pretraining for `pretrain` (Algorithm 1): z ~ uniform on the sphere of radius
    sqrt(z_dim), drawn at each episode start (line 2), also for the evaluation episodes (their returns on
    the pretraining task mean little). Its snapshots hold the networks, the config and ρ: `reward_samples`
    uniform replay states with their physics, from which zero-shot inference recomputes rewards."""

    code_modules = (*TRAINING_CODE, "rl.contrastive.agent")

    def __init__(self, objective: str):
        if objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {objective!r}; valid objectives: {', '.join(OBJECTIVES)}")
        self.objective = objective
        self.name = f"contrastive_{objective}"

    def adjust(self, profile: Profile) -> Profile:
        """The profile with this objective in its contrastive config (run.json records the objective used)."""
        return dataclasses.replace(
            profile, contrastive=dataclasses.replace(profile.contrastive, objective=self.objective)
        )

    def settings(self, profile: Profile) -> dict:
        return dict(contrastive=dataclasses.asdict(profile.contrastive))

    def snapshot_frames(self, profile: Profile) -> tuple[int, ...]:
        return tuple(sorted({*profile.snapshot_frames, profile.pretrain_frames}))

    def make_agent(self, env, profile: Profile):
        return ContrastiveAgent(env.obs_dim, env.action_dim, profile.contrastive, device=resolve_device())

    def schedules(self, profile: Profile, rng, eval_rng):
        d = profile.contrastive.z_dim
        return UniformSphere(d, rng), UniformSphere(d, eval_rng)

    def snapshot(self, agent, replay, frame: int, seed: int) -> dict:
        # ρ from its own generator, a function of (seed, frame): snapshots leave the training draws alone,
        # and a run resumed from a checkpoint writes the same snapshot as an uninterrupted one
        rho_rng = np.random.default_rng([seed, frame, 20_000])
        return dict(
            objective=self.objective,
            contrastive_config=dataclasses.asdict(agent.cfg),
            rho=sample_rho(replay, rho_rng, agent.cfg.reward_samples),
            **agent.networks_state(),
        )


def pretrain(
    domain: str,
    seed: int,
    profile: Profile,
    out_dir,
    progress: bool = True,
    algorithm: PretrainingAlgorithm | None = None,
    fingerprint_of=None,
    provenance: dict | None = None,
) -> Trained:
    """Reward-free pretraining on the domain's pretraining env (DIAYN by default), writing snapshots at the
    algorithm's snapshot frames. From the caller (pipeline/runs.py): `fingerprint_of(settings)`, the run's
    fingerprint (what its checkpoints and snapshots carry; None: none), and `provenance`."""
    algorithm = algorithm or DIAYN()
    profile = algorithm.adjust(profile)
    out_dir = Path(out_dir)
    check_writable(out_dir)
    settings = pretrain_settings(profile, algorithm)
    fp = fingerprint_of(settings) if fingerprint_of else dict(digest=None, settings=settings)
    s = setup_pretrain(domain, seed, profile, out_dir, algorithm, fp if fingerprint_of else {}, provenance)

    def save_snapshot(frame: int, replay) -> None:
        snap = snapshot_record(domain, s, algorithm, replay, frame, fp["settings"], fp["digest"])
        write_snapshot(out_dir, frame, snap)

    return train(s.run, s.env, s.eval_env, s.agent, s.schedule, s.eval_schedule, s.rng, save_snapshot, progress)


def setup_pretrain(
    domain: str,
    seed: int,
    profile: Profile,
    out_dir: Path,
    algorithm: PretrainingAlgorithm,
    fingerprint: dict,
    provenance: dict | None,
) -> Setup:
    """One pretraining seeded and set up on the domain's pretraining env (`profile` as `algorithm.adjust` gave it)."""
    task = envs.PRETRAIN_TASK[domain]
    rng = seed_everything(seed)
    env, eval_env = envs.make_env(task, seed), envs.make_env(task, eval_seed(seed))
    agent = algorithm.make_agent(env, profile)
    schedule, eval_schedule = algorithm.schedules(profile, rng, np.random.default_rng(eval_seed(seed)))
    run = Run(
        "pretrain",
        task,
        algorithm.name,
        seed,
        profile,
        profile.pretrain_frames,
        out_dir,
        algorithm.snapshot_frames(profile),
        fingerprint=fingerprint,
        provenance=provenance or {},
    )
    return Setup(run, env, eval_env, agent, schedule, eval_schedule, rng)


def snapshot_record(
    domain: str, s: Setup, algorithm: PretrainingAlgorithm, replay, frame: int, settings: dict, digest: str | None
) -> dict:
    """What a snapshot file holds: what a fine-tuning checks it against (`settings`: the algorithm's, which a
    batched member shares with its single run; `digest`: the fingerprint, which tells them apart), then the
    algorithm's weights at `frame`."""
    return dict(
        domain=domain,
        task=s.run.task,
        obs_dim=s.env.obs_dim,
        action_dim=s.env.action_dim,
        frame=frame,
        seed=s.run.seed,
        profile=s.run.profile.name,
        settings=settings,
        fingerprint=digest,
        **algorithm.snapshot(s.agent, replay, frame, s.run.seed),
    )
