"""Several seeds of one run in one process: each member set up, checkpointed and written as its single run is, trained in lockstep."""

from __future__ import annotations

import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from paperlib.experiment import resume
from paperlib.experiment.finetuning import setup_finetune
from paperlib.experiment.methods import Method
from paperlib.experiment.pretraining import DIAYN, setup_pretrain, snapshot_record
from paperlib.experiment.profiles import Profile
from paperlib.experiment.settings import finetune_settings, pretrain_settings
from paperlib.experiment.snapshots import load_snapshot, write_snapshot
from paperlib.experiment.training import RunInterrupted, Setup, Trained, eval_row, finite_metrics, progress_bar
from paperlib.rl import checkpoint
from paperlib.rl.batched import BatchedDDPGAgent, member_metrics
from paperlib.rl.checkpoint import Checkpointer, check_disk_space, check_writable
from paperlib.rl.replay import ReplayBuffer

# A batched member is a replicate of its single run, not a copy: its arithmetic runs in batched kernels, whose
# rounding may differ. Its settings say so (`batched`), so that its fingerprint tells it from a single run's.
BATCHED_SETTING = "batched"


@dataclass
class Member(Setup):
    """One seed of a batched run: all that its single run would hold (its `agent`: the weights it starts from;
    checkpoints and snapshots are written from it), but its agent's training."""

    torch_rng: torch.Generator | None = None  # where its single run's global torch generator would stand
    replay: ReplayBuffer | None = None
    ckpt: Checkpointer | None = None

    @classmethod
    def of(cls, s: Setup) -> Member:
        """The member of a run set up as its single run (`s`), its torch stream taken where the run's stands."""
        return cls(**{f.name: getattr(s, f.name) for f in fields(Setup)}, torch_rng=_torch_stream(s.agent.device))


def check_seeds(seeds, out_dirs) -> tuple[int, ...]:
    seeds = tuple(int(s) for s in seeds)
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"a batched run needs distinct seeds, got {list(seeds)}")
    if len(out_dirs) != len(seeds):
        raise ValueError(f"one output folder per seed: {len(seeds)} seeds, {len(out_dirs)} folders")
    for folder in out_dirs:
        check_writable(folder)
    return seeds


def _torch_stream(device: torch.device) -> torch.Generator:
    """A generator standing where the global one of `device` stands now: what a single run would draw from next
    (its noise is drawn on its agent's device, from that device's generator)."""
    g = torch.Generator(device=device)
    g.set_state(torch.cuda.get_rng_state(device) if device.type == "cuda" else torch.get_rng_state())
    return g


def batched_settings(settings: dict) -> dict:
    """A single run's settings, marked as a batched member's."""
    return {**settings, BATCHED_SETTING: True}


def pretrain_members(
    domain: str,
    seeds,
    profile: Profile,
    out_dirs,
    progress: bool = True,
    fingerprint_of=None,
    provenance: dict | None = None,
) -> list[Trained]:
    """DIAYN pretraining of `seeds` on `domain`, one member per seed, each writing into its own out_dirs[k]
    what `pretraining.pretrain` writes for that seed (snapshots included)."""
    out_dirs = [Path(d) for d in out_dirs]
    seeds = check_seeds(seeds, out_dirs)
    algorithm = DIAYN()
    plain = pretrain_settings(profile, algorithm)
    fp = fingerprint_of(batched_settings(plain)) if fingerprint_of else dict(digest=None)
    members = []
    for seed, out_dir in zip(seeds, out_dirs):
        s = setup_pretrain(domain, seed, profile, out_dir, algorithm, fp if fingerprint_of else {}, provenance)
        members.append(Member.of(s))

    def save_snapshot(member: Member, frame: int) -> None:
        # the settings a fine-tuning checks it against are the algorithm's; the fingerprint tells batched apart
        write_snapshot(
            member.run.out_dir,
            frame,
            snapshot_record(domain, member, algorithm, member.replay, frame, plain, fp["digest"]),
        )

    return train_members(members, save_snapshot, progress)


def finetune_members(
    task: str,
    method: Method,
    seeds,
    profile: Profile,
    out_dirs,
    snapshots=None,
    frames: int | None = None,
    progress: bool = True,
    fingerprint_of=None,
    provenance: dict | None = None,
) -> list[Trained]:
    """Fine-tune `seeds` on `task` with `method`, one member per seed, member k from its own pretraining
    snapshot file snapshots[k] (pretrained methods), each writing into out_dirs[k] what `finetuning.finetune`
    writes for that seed."""
    out_dirs = [Path(d) for d in out_dirs]
    seeds = check_seeds(seeds, out_dirs)
    frames = profile.finetune_frames if not frames else int(frames)
    snaps = [None] * len(seeds)
    if method.pretrained:
        if snapshots is None or len(snapshots) != len(seeds):
            raise ValueError(f"method {method.name!r} starts from pretraining snapshots: pass one per seed")
        snaps = [load_snapshot(s, task, profile, DIAYN()) for s in snapshots]  # every file checked before any work
        if len({s["frame"] for s in snaps}) != 1:
            raise ValueError(f"the members' snapshots are of different frames: {[s['frame'] for s in snaps]}")
    snapshot_frame = snaps[0]["frame"] if snaps[0] else 0
    settings = batched_settings(finetune_settings(profile, method, frames, snapshot_frame))
    fp = fingerprint_of(settings) if fingerprint_of else {}
    members = [
        Member.of(
            setup_finetune(
                task, method, seed, profile, out_dir, frames, snap, snapshots[k] if snap else None, fp, provenance
            )
        )
        for k, (seed, out_dir, snap) in enumerate(zip(seeds, out_dirs, snaps))
    ]
    return train_members(members, None, progress)


def evaluate_members(members: list[Member], agent: BatchedDDPGAgent, episodes: int) -> list[np.ndarray]:
    """Each member's returns over `episodes` episodes of its eval env, acting with its mean action (all members'
    actions in one call); what `rollouts.evaluate` gives each member's single run."""
    returns = np.zeros((len(members), episodes))
    for m in members:
        m.eval_schedule.evaluation_start()
    for e in range(episodes):
        steps = [m.eval_env.reset() for m in members]
        metas = [m.eval_schedule.episode_start() for m in members]
        t = 0
        while not _episode_over(steps):
            actions = agent.act(np.stack([s.observation for s in steps]), np.stack(metas), explore=False)
            steps = [m.eval_env.step(a) for m, a in zip(members, actions)]
            for k, s in enumerate(steps):
                returns[k, e] += s.reward
            t += 1
            metas = [m.eval_schedule.after_step(t) for m in members]
    return list(returns)


def _episode_over(steps) -> bool:
    """Whether the members' episodes ended; they must end together (tasks of one fixed episode length)."""
    ends = {bool(s.last()) for s in steps}
    if len(ends) != 1:
        raise RuntimeError("the members' episodes ended at different steps: batched runs need tasks of fixed length")
    return ends.pop()


def _member_state(member: Member, agent: BatchedDDPGAgent, k: int, frame: int, elapsed: float, curve, logged):
    """Member k's checkpoint: exactly what its single run's checkpoint holds (resume.training_state)."""
    agent.write_member(k, member.agent)
    # training_state reads the global CPU generator, which a single run on the CPU draws from: put member k's
    # stream there (a run on a GPU keeps no GPU generator state in its checkpoint, single or batched)
    if member.torch_rng.device.type == "cpu":
        torch.set_rng_state(member.torch_rng.get_state())
    return resume.training_state(
        member.run, frame, elapsed, curve, logged, member.agent, member.replay, member.rng, member.eval_schedule,
        member.env, member.eval_env,
    )  # fmt: skip


def _resume(members: list[Member]):
    """The members' newest valid checkpoints restored, or nothing if none has one; they must stand at one frame."""
    states = [m.ckpt.newest_valid(log=lambda msg: print(msg, flush=True)) for m in members]
    if all(s is None for s in states):
        return [([], []) for _ in members], 0, 0.0
    frames = [None if s is None else s["frame"] for s in states]
    if len(set(frames)) != 1:
        raise RuntimeError(
            "the members' checkpoints stand at different frames "
            + ", ".join(f"seed {m.run.seed}: {f if f is not None else 'none'}" for m, f in zip(members, frames))
            + ": a batched run resumes only as a whole. They are left as they are; run the seeds as single runs, "
            "or delete their checkpoints folders to start afresh."
        )
    tables = []
    for m, state in zip(members, states):
        curve, logged, frame, elapsed = resume.restore(
            state, m.run, m.ckpt.folder, m.agent, m.replay, m.rng, m.eval_schedule, m.env, m.eval_env
        )
        m.torch_rng = _torch_stream(m.agent.device)  # restore() put the member's stream in the global generator
        tables.append((curve, logged))
    return tables, frames[0], elapsed


def train_members(members: list[Member], on_snapshot=None, progress: bool = True) -> list[Trained]:
    """Train the members for their run's frames in lockstep, as `training.train` trains each one: the same
    seed frames, updates, evaluations, snapshots and checkpoints, frame for frame, with one batched agent."""
    lead = members[0].run
    p, cfg, frames = lead.profile, members[0].agent.cfg, lead.frames
    seeds = [m.run.seed for m in members]
    for k, m in enumerate(members):
        env = m.env
        m.replay = ReplayBuffer(
            min(p.replay_capacity, frames), env.obs_dim, env.action_dim, m.schedule.meta.shape[0],
            env.physics_state().shape[0],
        )  # fmt: skip
        m.ckpt = Checkpointer(m.run.out_dir / "checkpoints", p.checkpoint_every_frames, p.checkpoint_every_seconds)
        check_disk_space(m.run.out_dir, (checkpoint.KEEP + 1) * (m.replay.nbytes + 64 * 2**20))
        m.run.info.setdefault("code", m.run.provenance.get("code"))
        m.run.info[BATCHED_SETTING] = dict(seeds=seeds, member=k)
    tables, frame, elapsed = _resume(members)
    for m in members:
        here = m.run.provenance.get("machine")
        m.run.info["machines"] = [*(x for x in m.run.info.get("machines", []) if x != here), *([here] * bool(here))]
    agent = BatchedDDPGAgent([m.agent for m in members], [m.torch_rng for m in members])
    start = time.perf_counter() - elapsed
    action_dim = members[0].env.action_dim

    def record_eval(frame):
        for (curve, _), m, returns in zip(tables, members, evaluate_members(members, agent, p.eval_episodes)):
            curve.append(eval_row(m.run, frame, returns, wall_s=round(time.perf_counter() - start, 2)))
        return np.mean([curve[-1]["episode_return"] for curve, _ in tables])

    desc = f"{lead.phase} {lead.task} {lead.method} seeds {','.join(map(str, seeds))}"
    bar = progress_bar(total=frames, initial=frame, desc=desc, disable=not progress, mininterval=10, smoothing=0.05)
    log_every = max(1, (frames - p.seed_frames) // (200 * cfg.update_every))
    steps = [m.env.reset() for m in members]
    metas = [m.schedule.episode_start() for m in members]
    steps_in_episode = 0
    with members[0].ckpt as lead_ckpt:  # the lead member's checkpointer catches the stop signals for all
        while frame < frames:
            if frame % p.eval_every == 0:
                bar.set_postfix(eval_return=f"{record_eval(frame):.1f}")
            obs = [s.observation for s in steps]
            if frame < p.seed_frames:
                actions = [m.rng.uniform(-1, 1, action_dim).astype(np.float32) for m in members]
            else:
                actions = agent.act(np.stack(obs), np.stack(metas), explore=True)
            steps = [m.env.step(a) for m, a in zip(members, actions)]
            steps_in_episode += 1
            for m, o, a, s, meta in zip(members, obs, actions, steps, metas):
                m.replay.add(o, a, s.reward, s.discount, s.observation, meta, m.env.physics_state(), last=s.last())
            if frame >= p.seed_frames and frame % cfg.update_every == 0:
                metrics = agent.learn([m.replay for m in members], [m.rng for m in members])
                if (frame // cfg.update_every) % log_every == 0:
                    fps = (frame + 1) / (time.perf_counter() - start)
                    for k, ((_, logged), m) in enumerate(zip(tables, members)):
                        logged.append(
                            dict(frame=frame, fps=fps, **finite_metrics(member_metrics(metrics, k), m.run, frame))
                        )
            frame += 1
            bar.update(1)
            if on_snapshot is not None and frame in lead.snapshot_frames:
                for k, m in enumerate(members):
                    agent.write_member(k, m.agent)
                    on_snapshot(m, frame)
            if _episode_over(steps):
                if frame < frames and lead_ckpt.due(frame):
                    elapsed = time.perf_counter() - start
                    for k, (m, (curve, logged)) in enumerate(zip(members, tables)):
                        m.ckpt.save(frame, _member_state(m, agent, k, frame, elapsed, curve, logged))
                    if lead_ckpt.stop_requested:
                        raise RunInterrupted(
                            f"stopped by {lead_ckpt.stop_requested} at frame {frame}; each member's checkpoint "
                            f"written in its checkpoints folder: run the same command again to resume"
                        )
                steps = [m.env.reset() for m in members]
                metas = [m.schedule.episode_start() for m in members]
                steps_in_episode = 0
            else:
                metas = [m.schedule.after_step(steps_in_episode) for m in members]
        record_eval(frames)
    bar.close()
    seconds = round(time.perf_counter() - start, 2)
    trained = []
    for k, (m, (curve, logged)) in enumerate(zip(members, tables)):
        agent.write_member(k, m.agent)
        m.run.info["train_seconds"] = seconds
        m.run.info["frames_per_second"] = round(frames / seconds, 1)  # per member: each made all its frames
        trained.append(Trained(m.run, pd.DataFrame(curve), pd.DataFrame(logged)))
    return trained
